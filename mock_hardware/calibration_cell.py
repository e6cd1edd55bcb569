"""The simulated cell for hand-eye calibration: the arm holds a ChArUco board.

The board is a mocap body (nothing is dragged, so kinematic is enough)
rendered by MuJoCo with the printed board as its texture; the camera is the
cell's overhead camera, whose pose in the scene is the truth a calibration
is checked against. The arm is kinematic too: a move is refused when the
UR's inverse kinematics cannot reach it, and reported TCP poses can carry
noise to see how the residuals respond.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import mujoco
import numpy as np

from drivers.errors import CameraError, SafetyError
from drivers.kinematics import URKinematics
from drivers.protocols import ConnectedInWith
from drivers.types import CameraIntrinsics, Frame
from mock_hardware.scene import SimCameraConfig
from mock_hardware.ur_standin import T_WORLD_BASE

def _rot(axis: str, angle_rad: float) -> np.ndarray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return {
        "x": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
        "y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
        "z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]),
    }[axis]


def _T(R: np.ndarray, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


# The board hangs 6 cm below the flange facing the camera, turned and
# tilted a little as a hand-made mount would be.
DEFAULT_T_TCP_BOARD = _T(_rot("x", np.pi) @ _rot("z", np.radians(12)) @ _rot("x", np.radians(3)), [0.01, -0.005, 0.06])


class PrintedBoard(Protocol):
    """What the scene needs of a calibration board (calibration.board.BoardSpec): its size and its print."""

    @property
    def size_m(self) -> tuple[float, float]: ...

    def image(self, px_per_mm: float, margin_mm: float) -> np.ndarray: ...


@dataclass(frozen=True)
class CalibrationSceneConfig:
    board: PrintedBoard
    board_margin_mm: float = 10.0
    camera: SimCameraConfig = SimCameraConfig()
    # Tilt of the camera about the image x axis, to calibrate a camera that does not look straight down.
    camera_tilt_deg: float = 0.0
    T_world_base: tuple = tuple(map(tuple, T_WORLD_BASE))
    T_tcp_board: tuple = tuple(map(tuple, DEFAULT_T_TCP_BOARD))
    robot_model: str = "ur10e"
    texture_px_per_mm: float = 4.0

    def T_world_camera(self) -> np.ndarray:
        T = self.camera.T_world_camera()
        T[:3, :3] = T[:3, :3] @ _rot("x", np.radians(self.camera_tilt_deg))
        return T

    def T_base_camera_truth(self) -> np.ndarray:
        return np.linalg.inv(np.asarray(self.T_world_base)) @ self.T_world_camera()


def _fmt(values) -> str:
    return " ".join(f"{float(v):.9g}" for v in np.ravel(values))


def build_calibration_xml(config: CalibrationSceneConfig, texture_png: Path) -> str:
    w_m, h_m = config.board.size_m
    margin = config.board_margin_mm / 1000.0
    half = ((w_m + 2 * margin) / 2, (h_m + 2 * margin) / 2)
    R = config.T_world_camera()[:3, :3]
    # MuJoCo cameras look along their -z with y up; OpenCV's optical frame looks along +z with y down.
    mj_axes = R @ np.diag([1.0, -1.0, -1.0])
    pos = config.T_world_camera()[:3, 3]
    cam = config.camera
    return f"""
<mujoco model="robot_app_calibration">
  <visual>
    <global offwidth="{max(cam.width, 640)}" offheight="{max(cam.height, 480)}"/>
    <headlight ambient="0.5 0.5 0.5" diffuse="0.4 0.4 0.4" specular="0 0 0"/>
    <quality offsamples="4"/>
  </visual>
  <asset>
    <texture name="board_tex" type="2d" file="{texture_png}"/>
    <material name="board_mat" texture="board_tex" texrepeat="1 1" texuniform="false" specular="0" shininess="0"/>
    <material name="table_mat" rgba="0.80 0.78 0.74 1" specular="0.1"/>
  </asset>
  <worldbody>
    <light pos="0 0 2.0" dir="0 0 -1" diffuse="0.5 0.5 0.5" specular="0 0 0" castshadow="false"/>
    <camera name="overhead" pos="{_fmt(pos)}" xyaxes="{_fmt(mj_axes[:, 0])} {_fmt(mj_axes[:, 1])}" fovy="{cam.fovy_deg:.9f}"/>
    <geom name="table" type="plane" size="1.5 1.5 0.01" material="table_mat"/>
    <body name="board" mocap="true" pos="0 0 -1">
      <!-- The body frame is the printed face: the plate lies below it. -->
      <geom name="board" type="box" pos="0 0 -0.002" size="{half[0]:.9g} {half[1]:.9g} 0.002" material="board_mat" contype="0" conaffinity="0"/>
    </body>
  </worldbody>
</mujoco>
"""


class SimCalibrationCell:
    """Scene, board pose and renderer of the calibration cell."""

    def __init__(self, config: CalibrationSceneConfig) -> None:
        from PIL import Image

        self.config = config
        self._tmp = tempfile.TemporaryDirectory(prefix="robot_app_board_")
        texture = Path(self._tmp.name) / "board.png"
        image = config.board.image(px_per_mm=config.texture_px_per_mm, margin_mm=config.board_margin_mm)
        # MuJoCo maps the texture's first row to the top (+y) edge of the box face.
        Image.fromarray(np.dstack([image] * 3)).save(texture)
        self.model = mujoco.MjModel.from_xml_string(build_calibration_xml(config, texture))
        self.data = mujoco.MjData(self.model)
        self._renderer = mujoco.Renderer(self.model, config.camera.height, config.camera.width)
        self.T_world_base = np.asarray(config.T_world_base, dtype=float)
        self.T_tcp_board = np.asarray(config.T_tcp_board, dtype=float)
        self.hide_board()

    def close(self) -> None:
        self._renderer.close()
        self._tmp.cleanup()

    def set_tcp(self, T_base_tcp: np.ndarray) -> None:
        T_world_board = self.T_world_base @ T_base_tcp @ self.T_tcp_board
        self.data.mocap_pos[0] = T_world_board[:3, 3]
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, T_world_board[:3, :3].ravel())
        self.data.mocap_quat[0] = quat
        mujoco.mj_forward(self.model, self.data)

    def hide_board(self) -> None:
        """Lower the board out of view (below the table), for an empty-table capture."""
        self.data.mocap_pos[0] = [0.0, 0.0, -1.0]
        mujoco.mj_forward(self.model, self.data)

    def render(self) -> tuple[np.ndarray, np.ndarray]:
        self._renderer.update_scene(self.data, camera="overhead")
        rgb = self._renderer.render().copy()
        self._renderer.enable_depth_rendering()
        self._renderer.update_scene(self.data, camera="overhead")
        depth = self._renderer.render().astype(np.float32)
        self._renderer.disable_depth_rendering()
        return rgb, depth

    def intrinsics(self) -> CameraIntrinsics:
        return self.config.camera.intrinsics()

    def start_pose(self) -> np.ndarray:
        """A TCP pose holding the board flat, 35 cm above the middle of the table, facing the camera."""
        T_world_board = _T(np.eye(3), [0.0, 0.0, 0.35])
        return np.linalg.inv(self.T_world_base) @ T_world_board @ np.linalg.inv(self.T_tcp_board)


class SimBoardCamera(ConnectedInWith):
    """The overhead camera of the calibration cell, behind the Camera contract."""

    serial = "sim"

    def __init__(self, cell: SimCalibrationCell) -> None:
        self.cell = cell
        self._frame_number = 0
        self._connected = False

    def connect(self) -> None:
        self._connected = True

    def disconnect(self) -> None:
        self._connected = False

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return self.cell.intrinsics()

    def capture(self) -> Frame:
        if not self._connected:
            raise CameraError("the simulated camera is not connected; use it inside `with camera:`")
        rgb, depth = self.cell.render()
        self._frame_number += 1
        return Frame(rgb, depth, self.intrinsics, float(self._frame_number) / 30.0, self._frame_number, self.serial)


class SimBoardArm(ConnectedInWith):
    """A kinematic UR holding the board: reachable moves only, optional TCP read noise."""

    identity = "sim"

    def __init__(self, cell: SimCalibrationCell, tcp_noise_mm: float = 0.0, tcp_noise_deg: float = 0.0, seed: int = 0) -> None:
        self.cell = cell
        self.kinematics = URKinematics(cell.config.robot_model)
        self.tcp_noise_mm = tcp_noise_mm
        self.tcp_noise_deg = tcp_noise_deg
        self._rng = np.random.default_rng(seed)
        self._T_base_tcp = cell.start_pose()
        self._q: np.ndarray | None = None
        self.freedrive_active = False
        self.cell.set_tcp(self._T_base_tcp)

    def connect(self) -> None:
        pass

    def disconnect(self) -> None:
        pass

    def tcp_pose(self) -> np.ndarray:
        """The pose the controller reports: the true one plus reading noise."""
        T = self._T_base_tcp.copy()
        if self.tcp_noise_mm > 0 or self.tcp_noise_deg > 0:
            axis = self._rng.normal(size=3)
            axis /= np.linalg.norm(axis)
            angle = np.radians(self._rng.normal() * self.tcp_noise_deg)
            import cv2

            T[:3, :3] = T[:3, :3] @ cv2.Rodrigues(axis * angle)[0]
            T[:3, 3] += self._rng.normal(size=3) * self.tcp_noise_mm / 1000.0
        return T

    def reachable(self, T_base_tcp: np.ndarray) -> bool:
        return self.kinematics.ik(T_base_tcp, self._q).reached()

    def move_to(self, T_base_tcp: np.ndarray, speed_m_s: float = 0.1) -> None:
        result = self.kinematics.ik(T_base_tcp, self._q)
        if not result.reached():
            raise SafetyError(
                f"the pose at ({T_base_tcp[0, 3]:.3f}, {T_base_tcp[1, 3]:.3f}, {T_base_tcp[2, 3]:.3f}) m is out of reach; "
                "choose another"
            )
        self._q = result.q
        self._T_base_tcp = np.asarray(T_base_tcp, dtype=float).copy()
        self.cell.set_tcp(self._T_base_tcp)

    def freedrive(self, on: bool) -> None:
        self.freedrive_active = on

    def hand_guide(self, T_base_tcp: np.ndarray) -> None:
        """What a person does in freedrive: put the tool somewhere (tests script this)."""
        if not self.freedrive_active:
            raise SafetyError("the arm is not in freedrive; it cannot be moved by hand")
        self._T_base_tcp = np.asarray(T_base_tcp, dtype=float).copy()
        self.cell.set_tcp(self._T_base_tcp)

    def move_clear(self) -> None:
        """Take the board out of view (the empty-table capture for the plane)."""
        self.cell.hide_board()
