"""``robot-app calibrate``: the board, the hand-eye wizard, and verification."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import numpy as np
import typer

from drivers.errors import ConfigError, RobotAppError

calibrate_app = typer.Typer(help="Hand-eye calibration: print a board, run the wizard, verify.", no_args_is_help=True)

CellOpt = Annotated[str, typer.Option(help="'sim' (the simulated cell) or 'real' (RealSense + UR over RTDE).")]
BoardFileOpt = Annotated[
    Optional[Path], typer.Option(help="Board settings written by `calibrate board` (default: the default board).")
]


class TerminalIO:
    """The wizard's questions on the terminal."""

    def say(self, text: str) -> None:
        typer.echo(text)

    def ask(self, question: str, choices: str, default: str) -> str:
        while True:
            answer = typer.prompt(question, default=default, show_default=False).strip().lower()[:1] or default
            if answer in choices:
                return answer
            typer.echo(f"please answer one of: {', '.join(choices)}")

    def ask_value(self, question: str) -> str:
        return typer.prompt(question, default="", show_default=False)


def _board(board_file: Path | None):
    from calibration.board import BoardSpec

    return BoardSpec.load(board_file) if board_file else BoardSpec()


@calibrate_app.command("board")
def board_cmd(
    out: Annotated[Path, typer.Option(help="board.pdf or board.png; the settings go to the same name with .json.")],
    squares_x: Annotated[int, typer.Option(help="Squares across.")] = 7,
    squares_y: Annotated[int, typer.Option(help="Squares down.")] = 5,
    square_mm: Annotated[float, typer.Option(help="Square side, mm.")] = 40.0,
    marker_mm: Annotated[float, typer.Option(help="ArUco marker side, mm.")] = 30.0,
    dictionary: Annotated[str, typer.Option(help="OpenCV ArUco dictionary.")] = "DICT_5X5_100",
    margin_mm: Annotated[float, typer.Option(help="White margin around the board, mm.")] = 10.0,
    dpi: Annotated[int, typer.Option(help="Raster resolution of the board image.", min=72)] = 600,
) -> None:
    """Write a printable ChArUco board at exact millimetre scale (print at 100 %)."""
    from calibration.board import BoardSpec, write_board

    spec = BoardSpec(squares_x, squares_y, square_mm, marker_mm, dictionary)
    written = write_board(spec, out, margin_mm=margin_mm, dpi=dpi)
    w, h = spec.size_m
    typer.echo(f"board {squares_x}x{squares_y}, {w * 1000:.0f} x {h * 1000:.0f} mm plus {margin_mm:g} mm margins: "
               + ", ".join(str(p) for p in written))
    typer.echo("print at 100 % (no 'fit to page'), then measure one square: it must be "
               f"{square_mm:g} mm; glue the print flat on a rigid plate")


def _sim_rig(tilt_deg: float, noise_mm: float, noise_deg: float, board_file: Path | None):
    from calibration.board import BoardSpec
    from mock_hardware.calibration_cell import (
        CalibrationSceneConfig,
        SimBoardArm,
        SimBoardCamera,
        SimCalibrationCell,
    )

    board = _board(board_file) if board_file else BoardSpec()
    cell = SimCalibrationCell(CalibrationSceneConfig(board=board, camera_tilt_deg=tilt_deg))
    return cell, SimBoardCamera(cell), SimBoardArm(cell, tcp_noise_mm=noise_mm, tcp_noise_deg=noise_deg), board


def _real_rig(ip: str, model: str, serial: str | None, board_file: Path | None):
    from drivers.realsense import RealSenseCamera, RealSenseConfig
    from drivers.ur_arm import URArm, URConfig

    if board_file is None:
        raise ConfigError("on the real cell pass --board with the .json written by `robot-app calibrate board`")
    return None, RealSenseCamera(RealSenseConfig(serial=serial)), URArm(URConfig(ip=ip, model=model)), _board(board_file)


@calibrate_app.command("hand-eye")
def hand_eye_cmd(
    out: Annotated[Path, typer.Option(help="Calibration file to write.")] = Path("calibration.json"),
    cell: CellOpt = "sim",
    auto: Annotated[bool, typer.Option(help="Plan N diverse reachable poses and move there slowly (after you confirm).")] = False,
    poses: Annotated[int, typer.Option(help="Poses to collect (hand-eye solving needs at least 5).", min=5)] = 12,
    mode: Annotated[str, typer.Option(help="eye-to-hand (camera fixed, board on the tool) or eye-in-hand.")] = "eye-to-hand",
    board: BoardFileOpt = None,
    views: Annotated[Path, typer.Option(help="Folder for the detection images, poses.json and calibration.rrd.")] = Path("calibration_run"),
    speed: Annotated[float, typer.Option(help="Speed of the automatic moves, m/s (the arm's own move speed caps it).", min=0.005, max=0.25)] = 0.05,
    ip: Annotated[str, typer.Option(help="Robot IP (real cell).")] = "192.168.1.10",
    model: Annotated[str, typer.Option(help="UR model (real cell).")] = "ur5e",
    serial: Annotated[Optional[str], typer.Option(help="RealSense serial (real cell; default: the only one).")] = None,
    sim_camera_tilt_deg: Annotated[float, typer.Option(help="Simulated cell: tilt the camera this much.")] = 0.0,
    sim_tcp_noise_mm: Annotated[float, typer.Option(help="Simulated cell: noise on the reported TCP position.", min=0.0)] = 0.0,
    sim_tcp_noise_deg: Annotated[float, typer.Option(help="Simulated cell: noise on the reported TCP rotation.", min=0.0)] = 0.0,
    yes: Annotated[bool, typer.Option("--yes", help="Answer every question with its default (unattended).")] = False,
) -> None:
    """Guide a hand-eye calibration pose by pose, solve with every OpenCV method, save the best."""
    from calibration.hand_eye import rotation_angle_deg
    from calibration.wizard import ScriptedIO, WizardConfig, run_wizard

    mode_key = mode.replace("-", "_")
    if mode_key not in ("eye_to_hand", "eye_in_hand"):
        raise ConfigError(f"--mode must be eye-to-hand or eye-in-hand, not {mode!r}")
    if cell == "sim":
        if mode_key != "eye_to_hand":
            raise ConfigError("the simulated cell has its camera fixed above the table: use --mode eye-to-hand")
        if not auto:
            raise ConfigError("the simulated arm cannot be moved by hand; use --auto on the simulated cell")
        sim, camera, arm, spec = _sim_rig(sim_camera_tilt_deg, sim_tcp_noise_mm, sim_tcp_noise_deg, board)
    elif cell == "real":
        sim, camera, arm, spec = _real_rig(ip, model, serial, board)
    else:
        raise ConfigError(f"--cell must be sim or real, not {cell!r}")
    io = ScriptedIO([""] * (10 * poses + 10), echo=typer.echo) if yes else TerminalIO()
    config = WizardConfig(mode=mode_key, auto=auto, poses=poses, speed_m_s=speed, out_dir=views)
    with camera, arm:
        outcome = run_wizard(camera, arm, spec, io, config, out)
    if sim is not None:
        X, truth = outcome.calibration.T_camera, sim.config.T_base_camera_truth()
        dt = np.linalg.norm(X[:3, 3] - truth[:3, 3]) * 1000
        dr = rotation_angle_deg(X[:3, :3].T @ truth[:3, :3])
        typer.echo(f"simulated cell: camera pose off the scene's truth by {dt:.2f} mm and {dr:.3f} deg")
        sim.close()


@calibrate_app.command("verify")
def verify_cmd(
    calibration: Annotated[Path, typer.Option(help="Calibration file to check.")] = Path("calibration.json"),
    cell: CellOpt = "sim",
    pixels: Annotated[Optional[str], typer.Option(help="'u,v;u,v;...' pixels to visit (default: a grid over the garment area).")] = None,
    hover_mm: Annotated[float, typer.Option(help="Height of the tip above the table at each point.")] = 10.0,
    ip: Annotated[str, typer.Option(help="Robot IP (real cell).")] = "192.168.1.10",
    model: Annotated[str, typer.Option(help="UR model (real cell).")] = "ur5e",
    serial: Annotated[Optional[str], typer.Option(help="RealSense serial (real cell).")] = None,
    sim_camera_tilt_deg: Annotated[float, typer.Option(help="Simulated cell: the camera tilt it was calibrated with.")] = 0.0,
) -> None:
    """Move the tip above chosen pixels and report how far it is from where the pixel is."""
    from calibration.board import BoardSpec
    from calibration.calibration_file import CellCalibration
    from calibration.verify import grid_pixels, parse_pixels, verify_sim

    if cell == "sim":
        from mock_hardware.calibration_cell import (
            CalibrationSceneConfig,
            SimBoardArm,
            SimCalibrationCell,
        )

        cal = CellCalibration.load(calibration, camera_serial="sim", robot_identity="sim")
        sim = SimCalibrationCell(CalibrationSceneConfig(board=BoardSpec(), camera_tilt_deg=sim_camera_tilt_deg))
        points = parse_pixels(pixels) if pixels else grid_pixels(cal.intrinsics)
        report = verify_sim(cal, sim, SimBoardArm(sim), points, hover_mm / 1000.0)
        sim.close()
        for row in report.rows:
            typer.echo(f"pixel ({row.u:6.1f}, {row.v:6.1f}) -> table ({row.target_m[0]:+.4f}, {row.target_m[1]:+.4f}) m: "
                       f"tip off by {row.error_mm:.2f} mm")
        typer.echo(f"{len(report.rows)} points: mean {report.mean_mm:.2f} mm, max {report.max_mm:.2f} mm "
                   "(against the simulated scene's truth)")
        return
    if cell != "real":
        raise ConfigError(f"--cell must be sim or real, not {cell!r}")
    from calibration.verify import verify_real
    from drivers.realsense import RealSenseCamera, RealSenseConfig
    from drivers.ur_arm import URArm, URConfig

    with RealSenseCamera(RealSenseConfig(serial=serial)) as camera, URArm(URConfig(ip=ip, model=model)) as arm:
        cal = CellCalibration.load(calibration, camera_serial=camera.serial, robot_identity=arm.identity)
        if not pixels:
            raise RobotAppError("on the real cell pass --pixels with points you can see on the table (e.g. board corners)")
        report = verify_real(cal, arm, parse_pixels(pixels), hover_mm / 1000.0, TerminalIO())
    typer.echo(f"{len(report.rows)} points measured: mean {report.mean_mm:.2f} mm, max {report.max_mm:.2f} mm")
