"""The hand-eye calibration wizard: guide the user pose by pose, solve, save.

The wizard talks to people only through a ``UserIO`` (the CLI's prompts,
or a script in the tests) and to hardware only through the ``Camera``
contract and a ``PosableArm``, so it runs the same on the simulated and
the real cell.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from calibration.board import BoardSpec
from calibration.calibration_file import CellCalibration
from calibration.detection import BoardDetection, detect_board, draw_detection
from calibration.hand_eye import MIN_POSES, HandEyeResult, calibrate
from calibration.plane import TablePlane, depth_to_points, fit_plane
from calibration.poses import PoseSpread, generate_poses
from drivers.errors import CalibrationError, SafetyError
from drivers.protocols import Camera


class PosableArm(Protocol):
    identity: str

    def tcp_pose(self) -> np.ndarray: ...

    def reachable(self, T_base_tcp: np.ndarray) -> bool: ...

    def move_to(self, T_base_tcp: np.ndarray, speed_m_s: float = 0.05) -> None: ...

    def freedrive(self, on: bool) -> None: ...

    def move_clear(self) -> None: ...


class UserIO(Protocol):
    def say(self, text: str) -> None: ...

    def ask(self, question: str, choices: str, default: str) -> str:
        """One of the characters of ``choices`` (Enter gives ``default``)."""
        ...

    def ask_value(self, question: str) -> str: ...


class ScriptedIO:
    """Answers from a list, for tests and unattended runs; records what was said."""

    def __init__(self, answers: list[str], on_ask: Callable[[str], None] | None = None,
                 echo: Callable[[str], None] | None = None) -> None:
        self.answers = list(answers)
        self.log: list[str] = []
        self.on_ask = on_ask
        self.echo = echo

    def say(self, text: str) -> None:
        self.log.append(text)
        if self.echo is not None:
            self.echo(text)

    def ask(self, question: str, choices: str, default: str) -> str:
        self.log.append(question)
        if self.on_ask is not None:
            self.on_ask(question)
        if not self.answers:
            raise CalibrationError(f"the script ran out of answers at: {question}")
        answer = self.answers.pop(0) or default
        if answer not in choices:
            raise CalibrationError(f"scripted answer {answer!r} is not one of {choices!r} at: {question}")
        return answer

    def ask_value(self, question: str) -> str:
        self.log.append(question)
        if not self.answers:
            raise CalibrationError(f"the script ran out of answers at: {question}")
        return self.answers.pop(0)


@dataclass
class WizardConfig:
    mode: str = "eye_to_hand"
    auto: bool = False
    poses: int = 12
    speed_m_s: float = 0.05
    min_corners: int = 8
    spread: PoseSpread = PoseSpread()
    seed: int = 0
    out_dir: Path = Path("calibration_run")


@dataclass
class PoseRecord:
    T_base_tcp: np.ndarray
    detection: BoardDetection
    image: Path


@dataclass
class WizardOutcome:
    calibration: CellCalibration
    result: HandEyeResult
    records: list[PoseRecord] = field(default_factory=list)


class CalibrationWizard:
    def __init__(self, camera: Camera, arm: PosableArm, board: BoardSpec, io: UserIO, config: WizardConfig,
                 log_rerun: bool = True) -> None:
        self.camera = camera
        self.arm = arm
        self.board = board
        self.io = io
        self.config = config
        self.records: list[PoseRecord] = []
        self.config.out_dir.mkdir(parents=True, exist_ok=True)
        self._rec = self._open_rerun() if log_rerun else None
        self._views = 0

    # --- the flow --------------------------------------------------------------------
    def run(self) -> WizardOutcome:
        c = self.config
        held = "held by the tool" if c.mode == "eye_to_hand" else "lying still on the table"
        self.io.say(f"Hand-eye calibration, {c.mode.replace('_', '-')}: the board ({self.board.squares_x}x"
                    f"{self.board.squares_y}, {self.board.square_mm:g} mm squares) is {held}.")
        if c.auto:
            self._collect_auto()
        else:
            self._collect_manual()
        if len(self.records) < MIN_POSES:
            raise CalibrationError(f"{len(self.records)} poses kept, at least {MIN_POSES} needed; run the wizard again")
        result = calibrate(c.mode, [r.T_base_tcp for r in self.records],
                           [r.detection.T_camera_board for r in self.records], self._board_centre())
        self._report(result)
        plane = self._table_plane(result)
        calibration = CellCalibration(
            camera_serial=str(getattr(self.camera, "serial", "")),
            robot_identity=self.arm.identity,
            mode=c.mode,
            T_camera=result.best.X,
            intrinsics=self.camera.intrinsics,
            table_plane=plane,
            method=result.best.method,
            methods=[{"method": s.method, "rms_translation_mm": s.rms_translation_mm, "rms_rotation_deg": s.rms_rotation_deg}
                     for s in result.all_methods],
            pose_residuals=[{"pose": i, "translation_mm": r.translation_mm, "rotation_deg": r.rotation_deg}
                            for i, r in zip(result.used_poses, result.best.residuals)],
            dropped_poses=result.dropped_poses,
            board=self.board.to_json(),
        )
        return WizardOutcome(calibration, result, self.records)

    def _collect_auto(self) -> None:
        c = self.config
        if c.mode == "eye_to_hand":
            start_hint = "the board faces the camera in the middle of the view, 30-50 cm above the table"
        else:
            start_hint = "the camera sees the whole board on the table from 40-60 cm"
        self._freedrive_to(f"Put the arm where {start_hint}")
        poses = generate_poses(self.arm.tcp_pose(), c.poses, self.arm.reachable, c.spread, c.seed)
        self.io.say(f"{len(poses)} reachable poses planned around this one; the arm moves at {c.speed_m_s * 1000:.0f} mm/s.")
        if self.io.ask("Keep clear of the arm. Start moving? [y/n]", "yn", "y") != "y":
            raise CalibrationError("calibration stopped before moving; nothing was saved")
        for i, T in enumerate(poses):
            try:
                self.arm.move_to(T, c.speed_m_s)
            except SafetyError as exc:
                self.io.say(f"pose {i + 1}: skipped ({exc})")
                continue
            if self._take_view(f"pose {i + 1}/{len(poses)}") == "finish":
                break

    def _collect_manual(self) -> None:
        c = self.config
        self.io.say(f"Freedrive: move the arm to {c.poses} poses, turning the tool 15-30 degrees about different "
                    "axes between them, keeping the whole board in view.")
        i = 0
        while len(self.records) < c.poses:
            i += 1
            finish = "f" if len(self.records) >= MIN_POSES else ""
            choice = self._freedrive_to(f"pose {i}: move the arm to a new pose", extra=finish)
            if choice == "f":
                break
            if self._take_view(f"pose {i}") == "finish":
                break

    def _freedrive_to(self, what: str, extra: str = "") -> str:
        self.arm.freedrive(True)
        try:
            finish = ", [f] to finish" if extra else ""
            return self.io.ask(f"{what}, then press Enter{finish}. [c]ontinue", "c" + extra, "c")
        finally:
            self.arm.freedrive(False)

    def _take_view(self, label: str) -> str:
        """Capture, show, and keep / retake / skip. Returns 'finish' to stop collecting."""
        while True:
            frame = self.camera.capture()
            T_base_tcp = self.arm.tcp_pose()
            self._views += 1
            path = self.config.out_dir / f"view_{self._views:03d}.png"
            try:
                detection = detect_board(frame.rgb, self.board, frame.intrinsics, self.config.min_corners)
            except CalibrationError as exc:
                self._save_view(path, frame.rgb, None, frame.intrinsics, f"rejected: {exc}")
                self.io.say(f"{label}: view rejected ({exc}); image {path}")
                if self.io.ask("[r]etake or [s]kip this pose?", "rs", "r") == "r":
                    continue
                return "skip"
            self._save_view(path, frame.rgb, detection, frame.intrinsics,
                            f"{len(detection.ids)} corners, {detection.reprojection_px:.2f} px")
            self.io.say(f"{label}: {len(detection.ids)} of {self.board.n_corners} corners, reprojection "
                        f"{detection.reprojection_px:.2f} px; image {path}")
            finish = "f" if len(self.records) + 1 >= MIN_POSES else ""
            choice = self.io.ask(f"[k]eep, [r]etake, [s]kip{', [f]inish' if finish else ''}?", "krs" + finish, "k")
            if choice == "r":
                continue
            if choice == "s":
                return "skip"
            self.records.append(PoseRecord(T_base_tcp, detection, path))
            self._save_records()
            return "finish" if choice == "f" else "next"

    def _save_records(self) -> None:
        """Every kept pose on disk as it is kept, so a failed solve loses no views."""
        import json

        rows = [{"T_base_tcp": r.T_base_tcp.tolist(), "T_camera_board": r.detection.T_camera_board.tolist(),
                 "corners": len(r.detection.ids), "reprojection_px": r.detection.reprojection_px, "image": r.image.name}
                for r in self.records]
        (self.config.out_dir / "poses.json").write_text(json.dumps({"mode": self.config.mode, "poses": rows}, indent=1))

    # --- results ---------------------------------------------------------------------
    def _board_centre(self) -> np.ndarray:
        w, h = self.board.size_m
        return np.array([w / 2, h / 2, 0.0])

    def _report(self, result: HandEyeResult) -> None:
        lines = ["method       rms mm   rms deg"]
        for s in result.all_methods:
            mark = "  <- used" if s is result.best else ""
            lines.append(f"{s.method:<11} {s.rms_translation_mm:7.2f}  {s.rms_rotation_deg:8.3f}{mark}")
        lines.append("pose  residual mm  residual deg")
        for i, r in zip(result.used_poses, result.best.residuals):
            lines.append(f"{i + 1:>4}  {r.translation_mm:11.2f}  {r.rotation_deg:12.3f}")
        if result.dropped_poses:
            lines.append("dropped as outliers: poses " + ", ".join(str(i + 1) for i in result.dropped_poses))
        self.io.say("\n".join(lines))

    def _table_plane(self, result: HandEyeResult) -> TablePlane:
        if self.config.mode == "eye_to_hand":
            self.io.say("Moving the arm clear to see the empty table.")
            self.arm.move_clear()
            T_base_camera = result.best.X
        else:
            T_base_camera = self.arm.tcp_pose() @ result.best.X
        frame = self.camera.capture()
        plane = fit_plane(depth_to_points(frame.depth_m, frame.intrinsics, T_base_camera))
        self.io.say(f"Table plane: {plane.tilt_deg():.2f} deg from level, at {plane.offset_m * 1000:.1f} mm, "
                    f"fit rms {plane.rms_m * 1000:.2f} mm")
        return plane

    # --- images and Rerun ---------------------------------------------------------------
    def _open_rerun(self):
        import rerun as rr

        rec = rr.RecordingStream("robot-app-calibration")
        rec.save(str(self.config.out_dir / "calibration.rrd"))
        return rec

    def _save_view(self, path: Path, rgb: np.ndarray, detection: BoardDetection | None, intrinsics, message: str) -> None:
        from PIL import Image

        overlay = draw_detection(rgb, detection, self.board, intrinsics, message)
        Image.fromarray(overlay).save(path)
        if self._rec is not None:
            import rerun as rr

            self._rec.set_time("view", sequence=self._views)
            self._rec.log("camera/detection", rr.Image(overlay))
            self._rec.log("camera/status", rr.TextLog(message))

    def close(self) -> None:
        if self._rec is not None:
            self._rec.flush()


def run_wizard(camera: Camera, arm: PosableArm, board: BoardSpec, io: UserIO, config: WizardConfig,
               out: Path, log_rerun: bool = True) -> WizardOutcome:
    """Run the wizard and save the calibration; what was recorded survives a failure."""
    wizard = CalibrationWizard(camera, arm, board, io, config, log_rerun)
    try:
        outcome = wizard.run()
        outcome.calibration.save(out)
    finally:
        wizard.close()
    io.say(f"Saved the calibration to {out}")
    return outcome
