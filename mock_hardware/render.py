"""Headless rendering of the overhead camera: RGB, depth in metres, mask.

Set ``MUJOCO_GL=egl`` (mesa's EGL) before importing mujoco on a machine
without a display; the CLI and the tests do.
"""

from __future__ import annotations

import mujoco
import numpy as np

from drivers.types import Frame
from mock_hardware.cell import SimCell


class CellRenderer:
    def __init__(self, cell: SimCell) -> None:
        self.cell = cell
        cam = cell.camera
        self._renderer = mujoco.Renderer(cell.model, cam.height, cam.width)
        self._frame_number = 0
        self._hide_garment = mujoco.MjvOption()
        self._hide_garment.flexgroup[:] = 0

    def close(self) -> None:
        self._renderer.close()

    def __enter__(self) -> "CellRenderer":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _update(self, hide_garment: bool = False) -> None:
        option = self._hide_garment if hide_garment else None
        self._renderer.update_scene(self.cell.data, camera="overhead", scene_option=option)

    def rgb(self, hide_garment: bool = False) -> np.ndarray:
        self._renderer.disable_depth_rendering()
        self._renderer.disable_segmentation_rendering()
        self._update(hide_garment)
        return self._renderer.render().copy()

    def depth_m(self, hide_garment: bool = False) -> np.ndarray:
        self._renderer.enable_depth_rendering()
        self._update(hide_garment)
        depth = self._renderer.render().astype(np.float32)
        self._renderer.disable_depth_rendering()
        return depth

    def garment_mask(self) -> np.ndarray:
        """Pixels where the garment is the first thing the camera sees."""
        self._renderer.enable_segmentation_rendering()
        self._update()
        seg = self._renderer.render()
        self._renderer.disable_segmentation_rendering()
        return seg[:, :, 1] == int(mujoco.mjtObj.mjOBJ_FLEX)

    def frame(self, hide_garment: bool = False) -> Frame:
        """One capture; ``hide_garment`` shows the empty table (a background)."""
        self._frame_number += 1
        return Frame(
            rgb=self.rgb(hide_garment),
            depth_m=self.depth_m(hide_garment),
            intrinsics=self.cell.camera.intrinsics(),
            timestamp_s=float(self.cell.data.time),
            frame_number=self._frame_number,
            camera_serial="sim",
        )
