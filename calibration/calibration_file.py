"""The calibration file: camera pose in the robot base frame, intrinsics, table plane.

JSON, one file per cell. It names the camera serial and robot it belongs
to and when it was made; loading refuses a file for other hardware, a
damaged file and one written in an older format, each saying what to do.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from calibration.plane import TablePlane
from calibration.table_mapping import TableMapper
from drivers.errors import CalibrationError
from drivers.types import CameraIntrinsics

CALIBRATION_FORMAT = "robot-app-calibration"
CALIBRATION_VERSION = 1


@dataclass
class CellCalibration:
    camera_serial: str
    robot_identity: str
    mode: str  # "eye_to_hand" or "eye_in_hand"
    # eye_to_hand: T_base_camera; eye_in_hand: T_tcp_camera.
    T_camera: np.ndarray
    intrinsics: CameraIntrinsics
    table_plane: TablePlane
    method: str = ""
    # Per method: rms residuals; per pose: residuals of the chosen method.
    methods: list[dict] = field(default_factory=list)
    pose_residuals: list[dict] = field(default_factory=list)
    dropped_poses: list[int] = field(default_factory=list)
    board: dict = field(default_factory=dict)
    created_utc: str = field(default_factory=lambda: datetime.now(timezone.utc).isoformat(timespec="seconds"))
    version: int = CALIBRATION_VERSION

    def T_base_camera(self, T_base_tcp: np.ndarray | None = None) -> np.ndarray:
        """The camera in the base frame (eye-in-hand: at the given TCP pose)."""
        if self.mode == "eye_to_hand":
            return self.T_camera
        if T_base_tcp is None:
            raise CalibrationError("an eye-in-hand calibration needs the TCP pose the image was taken from")
        return np.asarray(T_base_tcp) @ self.T_camera

    def mapper(self, T_base_tcp: np.ndarray | None = None) -> TableMapper:
        return TableMapper(self.intrinsics, self.T_base_camera(T_base_tcp), plane=self.table_plane)

    # --- files ---------------------------------------------------------------
    def to_json(self) -> dict:
        return {
            "format": CALIBRATION_FORMAT,
            "version": self.version,
            "created_utc": self.created_utc,
            "camera_serial": self.camera_serial,
            "robot_identity": self.robot_identity,
            "mode": self.mode,
            "T_camera": np.asarray(self.T_camera).tolist(),
            "intrinsics": asdict(self.intrinsics),
            "table_plane": asdict(self.table_plane),
            "method": self.method,
            "methods": self.methods,
            "pose_residuals": self.pose_residuals,
            "dropped_poses": self.dropped_poses,
            "board": self.board,
        }

    def save(self, path: Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(json.dumps(self.to_json(), indent=2))
        tmp.replace(path)  # never leave a half-written calibration behind
        return path

    @classmethod
    def load(cls, path: Path, camera_serial: str | None = None, robot_identity: str | None = None) -> "CellCalibration":
        path = Path(path)
        redo = "run `robot-app calibrate hand-eye` to make a new one"
        if path.is_dir():
            raise CalibrationError(f"calibration file {path} is a folder; give the calibration.json inside it")
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            raise CalibrationError(f"calibration file {path} not found; {redo}") from None
        except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as exc:
            raise CalibrationError(f"calibration file {path} is corrupt ({exc}); {redo}") from None
        except OSError as exc:
            raise CalibrationError(f"calibration file {path} could not be read ({exc.strerror}); {redo}") from None
        if not isinstance(data, dict) or data.get("format") != CALIBRATION_FORMAT:
            raise CalibrationError(f"{path} is not a robot-app calibration file; {redo}")
        version = data.get("version")
        if not isinstance(version, int) or version < CALIBRATION_VERSION:
            raise CalibrationError(f"{path} is calibration format {version}, older than {CALIBRATION_VERSION}; {redo}")
        if version > CALIBRATION_VERSION:
            raise CalibrationError(f"{path} is calibration format {version}, newer than this robot-app reads; upgrade robot-app")
        try:
            T = np.asarray(data["T_camera"], dtype=float)
            if T.shape != (4, 4) or not np.all(np.isfinite(T)):
                raise ValueError("T_camera is not a 4x4 matrix of finite numbers")
            if not np.allclose(T[3], [0, 0, 0, 1]):
                raise ValueError("T_camera is not a 4x4 homogeneous transform")
            if not np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-6) or np.linalg.det(T[:3, :3]) < 0:
                raise ValueError("T_camera's rotation is not a proper rotation (orthonormal, determinant +1)")
            intr = data["intrinsics"]
            calibration = cls(
                camera_serial=str(data["camera_serial"]),
                robot_identity=str(data["robot_identity"]),
                mode=str(data["mode"]),
                T_camera=T,
                intrinsics=CameraIntrinsics(**{**intr, "distortion": tuple(intr.get("distortion", ()))}),
                table_plane=TablePlane(**{**data["table_plane"], "normal": tuple(data["table_plane"]["normal"])}),
                method=data.get("method", ""),
                methods=data.get("methods", []),
                pose_residuals=data.get("pose_residuals", []),
                dropped_poses=data.get("dropped_poses", []),
                board=data.get("board", {}),
                created_utc=str(data["created_utc"]),
                version=version,
            )
            _check_intrinsics(calibration.intrinsics)
            if not np.all(np.isfinite(calibration.table_plane.normal)) or not np.isfinite(calibration.table_plane.offset_m):
                raise ValueError("table_plane holds non-finite numbers")
        except (KeyError, TypeError, ValueError, AttributeError, OverflowError) as exc:
            raise CalibrationError(f"calibration file {path} is damaged ({exc}); {redo}") from None
        if camera_serial is not None and calibration.camera_serial != camera_serial:
            raise CalibrationError(
                f"{path} was made for camera {calibration.camera_serial}, but camera {camera_serial} is connected; "
                f"use that camera's calibration or {redo}"
            )
        if robot_identity is not None and calibration.robot_identity != robot_identity:
            raise CalibrationError(
                f"{path} was made for robot {calibration.robot_identity}, not {robot_identity}; {redo}"
            )
        return calibration


def _check_intrinsics(intr: CameraIntrinsics) -> None:
    values = (intr.width, intr.height, intr.fx, intr.fy, intr.cx, intr.cy, *intr.distortion)
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) for v in values):
        raise ValueError("intrinsics hold a value that is not a finite number")
    if intr.fx <= 0 or intr.fy <= 0:
        raise ValueError(f"intrinsics fx = {intr.fx}, fy = {intr.fy}: focal lengths must be positive")
    if intr.width < 1 or intr.height < 1 or not (0 <= intr.cx <= intr.width and 0 <= intr.cy <= intr.height):
        raise ValueError(f"intrinsics {intr.width}x{intr.height} with principal point ({intr.cx}, {intr.cy}) "
                         "outside the image")
