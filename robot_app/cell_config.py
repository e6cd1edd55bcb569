"""The real cell from a TOML file: camera, arm, calibration, background.

    [camera]                      # drivers.realsense.RealSenseConfig fields
    serial = "123456789012"       # or playback_file = "recording.db3"
    [arm]                         # drivers.ur_arm.URConfig fields
    ip = "192.168.1.10"
    model = "ur5e"
    press_force_n = 5.0
    workspace_lo = [-0.45, -0.75, -0.01]
    workspace_hi = [0.45, -0.2, 0.40]
    shorten_to_workspace = true   # cut a slide at the box's edge instead of refusing it
    [calibration]
    file = "calibration.json"     # from `robot-app calibrate hand-eye`
    [segmentation]
    background = "background.npz" # from `robot-app camera background`

Relative paths are relative to the TOML file.
"""

from __future__ import annotations

import numpy as np

import tomllib
from dataclasses import dataclass
from pathlib import Path

from drivers.config import build_config
from drivers.errors import ConfigError


@dataclass(frozen=True)
class RealCellConfig:
    path: Path
    camera: dict
    arm: dict
    calibration_file: Path
    background_file: Path

    @classmethod
    def load(cls, path: Path) -> "RealCellConfig":
        path = Path(path)
        try:
            data = tomllib.loads(path.read_text())
        except FileNotFoundError:
            raise ConfigError(f"cell config {path} not found; write one (see `robot-app run-trial --help`)") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"cell config {path} is not valid TOML: {exc}") from None
        except UnicodeDecodeError:
            raise ConfigError(f"cell config {path} is not text (UTF-8 TOML)") from None
        except OSError as exc:
            raise ConfigError(f"cell config {path} could not be read ({exc.strerror})") from None
        for section in ("camera", "arm", "calibration", "segmentation"):
            if section not in data:
                raise ConfigError(f"cell config {path} has no [{section}] section")
            if not isinstance(data[section], dict):
                raise ConfigError(f"cell config {path}: {section} must be a [{section}] section, not a value")
        unknown = sorted(set(data) - {"camera", "arm", "calibration", "segmentation"})
        if unknown:
            raise ConfigError(f"cell config {path}: unknown sections {', '.join(unknown)}; known: camera, arm, "
                              "calibration, segmentation")
        base = path.parent
        try:
            calibration = base / data["calibration"]["file"]
            background = base / data["segmentation"]["background"]
        except KeyError as exc:
            raise ConfigError(f"cell config {path} lacks {exc}: [calibration] file and [segmentation] background") from None
        except TypeError:
            raise ConfigError(f"cell config {path}: [calibration] file and [segmentation] background must be paths "
                              "(strings)") from None
        return cls(path, dict(data["camera"]), dict(data["arm"]), calibration, background)

    def check_files(self) -> None:
        """Read and check the calibration and the background now, before any hardware connects."""
        from calibration.calibration_file import CellCalibration
        from trials.segmentation import Background

        self.arm_config()
        self.camera_config()
        CellCalibration.load(self.calibration_file)
        Background.load(self.background_file)

    def camera_config(self):
        from drivers.realsense import RealSenseConfig

        values = dict(self.camera)
        if "playback_file" in values:
            values["playback_file"] = self.path.parent / values["playback_file"]
        return build_config(RealSenseConfig, values, f"{self.path} [camera]")

    def arm_config(self):
        from drivers.ur_arm import URConfig, Workspace

        values = dict(self.arm)
        lo, hi = values.pop("workspace_lo", None), values.pop("workspace_hi", None)
        if (lo is None) != (hi is None):
            raise ConfigError(f"{self.path}: give both workspace_lo and workspace_hi, or neither")
        if lo is not None:
            boxes = (lo, hi)
            if not all(isinstance(b, list) and len(b) == 3 and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                                    for v in b) for b in boxes) \
                    or not all(a < b for a, b in zip(lo, hi)):
                raise ConfigError(f"{self.path} [arm]: workspace_lo and workspace_hi must be [x, y, z] in metres, "
                                  f"lo below hi on every axis; got {lo!r} and {hi!r}")
            values["workspace"] = Workspace(tuple(lo), tuple(hi))
        for key in ("tcp_offset", "clear_pose"):
            if key in values:
                values[key] = tuple(values[key])
        return build_config(URConfig, values, f"{self.path} [arm]")


def real_trial_runner(cell: RealCellConfig, policy, folder: Path, config, flat_area_m2: float, echo=print,
                      alignment_target=None):
    """Connect the real camera and arm, check the calibration belongs to them, and wire a trial.

    ``alignment_target(intrinsics, T_base_camera, camera_height_m, table_z_m)`` gives an alignment trial's target mask
    and its description once the calibration is read; a target that does not fit disconnects before any move.
    """
    from robot_app.oracle import OracleRequest, refuse_on_real_cell

    if isinstance(policy, OracleRequest):
        refuse_on_real_cell()  # before anything connects
    from calibration.calibration_file import CellCalibration
    from drivers.realsense import RealSenseCamera
    from drivers.ur_arm import URArm
    from trials.runner import TrialRunner
    from trials.segmentation import Background, segment

    background = Background.load(cell.background_file)
    camera = RealSenseCamera(cell.camera_config())
    arm = URArm(cell.arm_config())
    camera.connect()
    try:
        arm.connect()
        calibration = CellCalibration.load(cell.calibration_file, camera_serial=camera.serial, robot_identity=arm.identity)
    except Exception:
        camera.disconnect()
        raise
    if calibration.mode != "eye_to_hand":
        raise ConfigError("run-trial needs the camera fixed above the table (an eye-to-hand calibration)")
    metadata = {"cell": "real", "config": str(cell.path), "calibration": str(cell.calibration_file),
                "calibrated_utc": calibration.created_utc}
    mapper = calibration.mapper()
    target = None
    if alignment_target is not None:
        try:
            intr = camera.intrinsics
            centre = mapper.pixel_to_table(intr.cx, intr.cy)  # the table under the optical axis
            height_m = float(np.linalg.norm(mapper.T_base_camera[:3, 3] - centre))
            target, described = alignment_target(intr, mapper.T_base_camera, height_m, float(centre[2]))
        except Exception:
            arm.disconnect()
            camera.disconnect()
            raise
        metadata.update(task="align", **described)
    return TrialRunner(camera, arm, policy, lambda frame: segment(frame, background), mapper,
                       flat_area_m2, folder, config, metadata, echo=echo, target_mask=target)
