"""A stereo depth camera's error, added to the simulated camera's exact depth.

The simulated depth is exact; a RealSense's is not. Its RMS error grows
with the square of the distance (stereo disparity: sigma_z = z^2 * subpixel
/ (focal * baseline); about 3-6 mm at 1.25 m for a D415/D435 before its
filters), and neighbouring pixels err together because the matcher
compares windows. The model: a Gaussian field drawn on a coarse grid
(``correlation_px`` apart) and smoothly upsampled, scaled to the RMS error
at each pixel's distance. Each capture draws its own field from
(seed, frame number), so a run repeats exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class DepthNoise:
    rms_m: float  # RMS error at reference_distance_m
    reference_distance_m: float = 1.25  # the simulated camera's height above the table
    correlation_px: int = 4  # pixels that err together (the matcher's window)
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.rms_m >= 0:
            raise ValueError(f"depth noise must be 0 or more, not {self.rms_m}")
        if self.correlation_px < 1:
            raise ValueError(f"the noise's correlation length must be at least 1 pixel, not {self.correlation_px}")

    def apply(self, depth_m: np.ndarray, frame_number: int) -> np.ndarray:
        """``depth_m`` with this camera's error; pixels with no depth (0) stay 0."""
        if self.rms_m == 0:
            return depth_m
        h, w = depth_m.shape
        rng = np.random.default_rng((self.seed, frame_number))
        coarse = rng.standard_normal((-(-h // self.correlation_px) + 1, -(-w // self.correlation_px) + 1))
        field = cv2.resize(coarse.astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC)
        field /= max(float(field.std()), 1e-9)  # upsampling smooths the variance away; restore unit RMS
        sigma = self.rms_m * (depth_m / self.reference_distance_m) ** 2
        return np.where(depth_m > 0, depth_m + sigma * field, 0.0).astype(np.float32)
