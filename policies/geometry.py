"""The network's image geometry: resolution, pixel <-> metre scale, d range.

The policy sees the camera image resized (not cropped) to
``width x height``; at the default 128 x 96 from the simulated 640 x 480
camera 1.25 m above the table, one pixel is 10.2 mm on the table. The
distance head's base unit scales with the width so that the pull range
stays [2.5, 30] px x (width / 128), i.e. 2.5 cm to 30 cm on the table.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from drivers.types import CameraIntrinsics

PAPER_D_B_PX = 10.0
D_SCALE = 2.75
D_OFFSET = 0.25
REFERENCE_WIDTH_PX = 128


@dataclass(frozen=True)
class PolicyImageSpec:
    width: int = 128
    height: int = 96

    @property
    def d_base_px(self) -> float:
        return PAPER_D_B_PX * self.width / REFERENCE_WIDTH_PX

    @property
    def d_range_px(self) -> tuple[float, float]:
        return (D_OFFSET * self.d_base_px, (D_OFFSET + D_SCALE) * self.d_base_px)

    def intrinsics(self, camera: CameraIntrinsics) -> CameraIntrinsics:
        return camera.scaled(self.width, self.height)

    def resize_rgb(self, rgb: np.ndarray) -> np.ndarray:
        if rgb.shape[:2] == (self.height, self.width):
            return rgb
        return cv2.resize(rgb, (self.width, self.height), interpolation=cv2.INTER_AREA)

    def resize_height(self, height_m: np.ndarray) -> np.ndarray:
        """A height map (metres above the table) at the policy's resolution: each pixel the mean it covers."""
        if height_m.shape == (self.height, self.width):
            return height_m.astype(np.float32)
        return cv2.resize(height_m.astype(np.float32), (self.width, self.height), interpolation=cv2.INTER_AREA)

    def resize_mask(self, mask: np.ndarray) -> np.ndarray:
        if mask.shape == (self.height, self.width):
            return mask.astype(bool)
        area = cv2.resize(mask.astype(np.float32), (self.width, self.height), interpolation=cv2.INTER_AREA)
        return area > 0.5

    def metres_per_px(self, camera: CameraIntrinsics, camera_height_m: float) -> float:
        """Size of one policy pixel on the table (looking straight down)."""
        return camera_height_m / self.intrinsics(camera).fx
