"""Mock camera and mock arm over the simulated cell (the drivers contracts)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from drivers.protocols import ConnectedInWith
from drivers.errors import SafetyError
from drivers.types import CameraIntrinsics, Frame, PullCommand, PullResult
from drivers.workspace import Workspace, longest_slide_inside, shortened_note
from mock_hardware.cell import SimCell, SimulationError
from mock_hardware.depth_noise import DepthNoise
from mock_hardware.pull import SimPullConfig, sim_pull
from mock_hardware.render import CellRenderer


class MockCamera(ConnectedInWith):
    """The cell's overhead camera. The robot base frame is the world frame.

    Its depth is exact unless ``depth_noise`` gives it a stereo camera's error,
    a new draw each capture (the background's too: take several, as
    ``robot-app camera background`` does on the real camera).
    """

    serial = "sim"

    def __init__(self, cell: SimCell, depth_noise: DepthNoise | None = None) -> None:
        self.cell = cell
        self.depth_noise = depth_noise
        self._renderer: CellRenderer | None = None
        self._noisy_frames = 0

    def connect(self) -> None:
        if self._renderer is None:
            self._renderer = CellRenderer(self.cell)

    def disconnect(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return self.cell.camera.intrinsics()

    @property
    def T_base_camera(self) -> np.ndarray:
        return self.cell.camera.T_world_camera()

    def capture(self) -> Frame:
        self.connect()
        assert self._renderer is not None
        frame = self._renderer.frame()
        if self.depth_noise is None:
            return frame
        return replace(frame, depth_m=self._noisy(frame.depth_m))

    def capture_background(self) -> Frame:
        """The empty table: the same view with the garment not drawn."""
        self.connect()
        assert self._renderer is not None
        frame = self._renderer.frame(hide_garment=True)
        if self.depth_noise is None:
            return frame
        return replace(frame, depth_m=self._noisy(frame.depth_m))

    def _noisy(self, depth_m: np.ndarray) -> np.ndarray:
        assert self.depth_noise is not None
        self._noisy_frames += 1  # each capture its own error, the same sequence every run
        return self.depth_noise.apply(depth_m, self._noisy_frames)

    def ground_truth_mask(self) -> np.ndarray:
        """The simulator's own garment mask (for checking segmentation)."""
        self.connect()
        assert self._renderer is not None
        return self._renderer.garment_mask()


class MockArm(ConnectedInWith):
    """The simulated tip, executing pulls with the simulated force control."""

    identity = "sim"

    def __init__(self, cell: SimCell, config: SimPullConfig = SimPullConfig(), margin_m: float = 0.04,
                 shorten_to_workspace: bool = True, min_slide_m: float = 0.03) -> None:
        self.cell = cell
        self.config = config
        # The table in the camera's view (the cell's frame is centred under
        # the camera), less a margin, so no pull drags the garment out of sight.
        half = np.array(cell.camera.view_extent_m) / 2 - margin_m
        self.workspace = Workspace((-half[0], -half[1], -0.01), (half[0], half[1], cell.camera.height_m))
        # As the UR driver does (drivers/ur_arm.py): a slide that would leave the
        # workspace is cut at its edge when at least min_slide_m remains.
        self.shorten_to_workspace = shorten_to_workspace
        self.min_slide_m = min_slide_m

    def connect(self) -> None:
        self.cell.park_tip()

    def disconnect(self) -> None:
        self.cell.park_tip()

    def tcp_pose(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, 3] = self.cell.tcp_xyz
        T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # tool z pointing down
        return T

    def move_clear(self) -> None:
        self.cell.park_tip()

    def pull(self, command: PullCommand) -> PullResult:
        start = np.asarray(command.start_base, dtype=float)
        direction = np.asarray(command.direction_base, dtype=float)
        direction = direction / max(float(np.linalg.norm(direction[:2])), 1e-12)
        distance, note = self._fitted_distance(start[:2], direction[:2], command.distance_m)
        end = start[:2] + direction[:2] * distance
        for name, point in (("start", start[:2]), ("end", end)):
            if not self.workspace.contains_xy(point):
                raise SafetyError(
                    f"pull {name} ({point[0]:.3f}, {point[1]:.3f}) m is outside the workspace "
                    f"({self.workspace.xy_text()}); choose another action"
                )
        theta = float(np.arctan2(direction[1], direction[0]))
        config = SimPullConfig(**{**self.config.__dict__, "press_force_n": command.press_force_n})
        before = self.cell.snapshot()
        try:
            result = sim_pull(self.cell, start[:2], theta, distance, config)
        except SimulationError as exc:
            # A numerical blow-up is the simulator's fault, not the action's
            # outcome: undo it and let the caller try the next action.
            self.cell.restore(before)
            self.cell.park_tip()
            raise SafetyError(f"simulated pull refused: {exc}; the cell was put back as it was") from None
        if note and not result.stop_reason:
            result = replace(result, stop_reason=note)
        return result

    def _fitted_distance(self, start: np.ndarray, direction: np.ndarray, distance_m: float) -> tuple[float, str]:
        """The slide length to execute, and a note when it was cut at the workspace's edge."""
        end = start + direction * distance_m
        leaves = self.workspace.contains_xy(start) and not self.workspace.contains_xy(end)
        if not (self.shorten_to_workspace and leaves):
            return distance_m, ""
        fitted = longest_slide_inside(start, direction, distance_m, self.workspace.lo[:2], self.workspace.hi[:2])
        if fitted < self.min_slide_m:
            return distance_m, ""  # too short to be worth making: refused below
        return fitted, shortened_note(distance_m, fitted)
