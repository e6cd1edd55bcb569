"""``robot-app camera``: the RealSense camera."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from drivers.errors import RobotAppError
from robot_app.cli_options import GarmentOpt, SeedOpt

camera_app = typer.Typer(help="The RealSense camera.", no_args_is_help=True)
@camera_app.command("list")
def camera_list() -> None:
    """List connected RealSense devices with their serials."""
    from drivers.realsense import list_devices

    devices = list_devices()
    if not devices:
        typer.echo("no RealSense camera connected")
    for d in devices:
        typer.echo(f"{d['serial']}  {d['name']}  firmware {d['firmware']}  USB {d['usb']}")


@camera_app.command("record")
def camera_record(
    out: Annotated[Path, typer.Option(help="Recording to write (.db3).")],
    seconds: Annotated[float, typer.Option(help="How long to record.")] = 5.0,
    serial: Annotated[Optional[str], typer.Option(help="Device serial (default: the only one).")] = None,
    from_sim: Annotated[bool, typer.Option(help="Record the simulated cell's camera instead (no hardware).")] = False,
    garment: GarmentOpt = "tshirt",
    seed: SeedOpt = 0,
) -> None:
    """Record colour + depth to a file the driver can play back (--cell config or tests)."""
    if out.suffix != ".db3":
        raise RobotAppError(f"{out}: current librealsense records ROS 2 bags; use a .db3 file name")
    if from_sim:
        from mock_hardware.drivers import MockCamera
        from mock_hardware.realsense_recording import write_recording
        from robot_app.sim_setup import make_sim_cell

        cell = make_sim_cell(garment, None, "hard", seed)
        with MockCamera(cell) as camera:
            frames = [camera.capture() for _ in range(max(1, int(seconds * 30)))]
        write_recording(out, frames)
        typer.echo(f"wrote {len(frames)} simulated frames to {out}")
        return
    from drivers.realsense import record_to_file

    n = record_to_file(out, seconds, serial)
    typer.echo(f"recorded {n} framesets to {out}")


@camera_app.command("background")
def camera_background(
    out: Annotated[Path, typer.Option(help="Where to save the empty-table model (.npz).")],
    serial: Annotated[Optional[str], typer.Option(help="Device serial (default: the only one).")] = None,
    frames: Annotated[int, typer.Option(help="Frames to average (depth holes are ignored).", min=1)] = 15,
) -> None:
    """Capture the empty table once, for garment segmentation on the real cell."""
    from drivers.realsense import RealSenseCamera, RealSenseConfig
    from trials.segmentation import Background

    with RealSenseCamera(RealSenseConfig(serial=serial)) as camera:
        shots = [camera.capture() for _ in range(max(1, frames))]
    Background.from_frames(shots).save(out)
    typer.echo(f"saved the empty-table background of {camera.serial} to {out}")


@camera_app.command("flat-area")
def camera_flat_area(
    background: Annotated[Optional[Path], typer.Option(help="Empty-table model from `camera background` (real camera).")] = None,
    serial: Annotated[Optional[str], typer.Option(help="Device serial (default: the only one).")] = None,
    from_sim: Annotated[bool, typer.Option(help="Measure a flat garment on the simulated cell instead.")] = False,
    garment: GarmentOpt = "tshirt",
    seed: SeedOpt = 0,
) -> None:
    """Measure the flat garment's area (m^2) from one capture, for `run-trial --flat-area-m2`."""
    from trials.coverage import mask_area_m2
    from trials.segmentation import Background, segment

    if from_sim:
        from mock_hardware.drivers import MockCamera
        from robot_app.sim_setup import make_sim_cell

        cell = make_sim_cell(garment, None, "flat", seed)
        with MockCamera(cell) as camera:
            model = Background.from_frame(camera.capture_background())
            frame = camera.capture()
        truth = f" (the simulated garment's own: {cell.flat_area_m2:.4f} m^2)"
    else:
        from drivers.realsense import RealSenseCamera, RealSenseConfig

        if background is None:
            raise RobotAppError("pass --background (capture it once with `robot-app camera background`)")
        model = Background.load(background)
        with RealSenseCamera(RealSenseConfig(serial=serial)) as camera:
            frame = camera.capture()
        truth = ""
    seg = segment(frame, model)
    area = mask_area_m2(seg.mask, frame.depth_m, frame.intrinsics)
    if seg.touches_border:
        typer.echo("warning: the garment touches the image border; the area is too small")
    typer.echo(f"flat area {area:.4f} m^2{truth}")


@camera_app.command("reset")
def camera_reset(serial: Annotated[str, typer.Option(help="Serial of the one device to reset.")]) -> None:
    """Hardware-reset one RealSense (never every camera on the bus)."""
    from drivers.realsense import hardware_reset

    hardware_reset(serial)
    typer.echo(f"reset {serial}")
