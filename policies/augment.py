"""Label-consistent augmentation of one training sample.

The camera looks straight down, so the physics of a pull does not change
when the whole scene is turned or mirrored on the table: the image, the
mask, the pull's start pixel and its direction all move together, and the
coverage label stays. Directions follow the image convention (theta from
+x towards +y, y down).
"""

from __future__ import annotations

import cv2
import numpy as np

# Rotations that would push more than this share of the garment out of view are not used.
MAX_MASK_LOSS = 0.02


def mirror_left_right(rgb: np.ndarray, mask: np.ndarray, action: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """x -> W-1-x, theta -> pi - theta."""
    out = action.copy()
    out[0] = mask.shape[1] - 1 - action[0]
    out[2] = np.pi - action[2]
    return rgb[:, ::-1], mask[:, ::-1], out


def mirror_top_bottom(rgb: np.ndarray, mask: np.ndarray, action: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """y -> H-1-y, theta -> -theta."""
    out = action.copy()
    out[1] = mask.shape[0] - 1 - action[1]
    out[2] = -action[2]
    return rgb[::-1], mask[::-1], out


def rotation_matrix(center_xy: tuple[float, float], angle_rad: float) -> np.ndarray:
    """2x3 affine turning the image by ``angle_rad`` about ``center_xy`` (from +x towards +y)."""
    # OpenCV's positive angle turns counter-clockwise on screen, i.e. from +x towards -y.
    return cv2.getRotationMatrix2D((float(center_xy[0]), float(center_xy[1])), -np.degrees(angle_rad), 1.0)


def rotate(
    rgb: np.ndarray, mask: np.ndarray, action: np.ndarray, angle_rad: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Turn the scene about the garment's centroid; None when that would lose the garment or the pull.

    ``action`` is (x_px, y_px, theta_rad, distance_px); the distance is
    unchanged (pixels are square).
    """
    H, W = mask.shape
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return None
    M = rotation_matrix((xs.mean(), ys.mean()), angle_rad)
    # Replicating the border continues the table's colour into the corners.
    rgb_r = cv2.warpAffine(np.ascontiguousarray(rgb), M, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    mask_r = cv2.warpAffine(mask.astype(np.uint8), M, (W, H), flags=cv2.INTER_NEAREST, borderValue=0).astype(bool)
    if mask_r.sum() < (1.0 - MAX_MASK_LOSS) * len(xs):
        return None
    x, y = M @ np.array([action[0], action[1], 1.0])
    xi, yi = int(round(x)), int(round(y))
    if not (0 <= xi < W and 0 <= yi < H) or not mask_r[yi, xi]:
        return None
    theta = (action[2] + angle_rad + np.pi) % (2 * np.pi) - np.pi
    return rgb_r, mask_r, np.array([x, y, theta, action[3]], dtype=action.dtype)


def augment(
    rgb: np.ndarray, mask: np.ndarray, action: np.ndarray, rng: np.random.Generator, rotations: bool = True
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A random mirror and (optionally) a random turn of one sample."""
    if rng.random() < 0.5:
        rgb, mask, action = mirror_left_right(rgb, mask, action)
    if rng.random() < 0.5:
        rgb, mask, action = mirror_top_bottom(rgb, mask, action)
    if rotations:
        turned = rotate(rgb, mask, action, rng.uniform(-np.pi, np.pi))
        if turned is not None:
            rgb, mask, action = turned
    return np.ascontiguousarray(rgb), np.ascontiguousarray(mask), action
