"""Hardware contracts and the real drivers (RealSense, UR over RTDE).

SDKs are imported lazily inside each driver module so that the simulated
cell works on machines where an SDK cannot load.
"""

from drivers.errors import (
    ArmError,
    CalibrationError,
    CameraError,
    ConfigError,
    GarmentError,
    PolicyError,
    RobotAppError,
    SafetyError,
)
from drivers.protocols import Arm, Camera
from drivers.types import CameraIntrinsics, Frame, PullAction, PullCommand, PullResult

__all__ = [
    "Arm",
    "ArmError",
    "CalibrationError",
    "Camera",
    "CameraError",
    "CameraIntrinsics",
    "ConfigError",
    "Frame",
    "GarmentError",
    "PolicyError",
    "PullAction",
    "PullCommand",
    "PullResult",
    "RobotAppError",
    "SafetyError",
]
