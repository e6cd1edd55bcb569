"""Label-consistent augmentation of one training image and its pulls.

The camera looks straight down, so the physics of a pull does not change
when the whole scene is turned or mirrored on the table: the image, the
mask, the pull's start pixel and its direction all move together, and the
coverage label stays. Directions follow the image convention (theta from
+x towards +y, y down). ``action`` is one pull (4,) or several pulls of the
same image (K, 4): (x_px, y_px, theta_rad, distance_px).
"""

from __future__ import annotations

import cv2
import numpy as np

# Rotations that would push more than this share of the garment out of view are not used.
MAX_MASK_LOSS = 0.02


def mirror_left_right(rgb: np.ndarray, mask: np.ndarray, action: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """x -> W-1-x, theta -> pi - theta."""
    out = action.copy()
    out[..., 0] = mask.shape[1] - 1 - action[..., 0]
    out[..., 2] = np.pi - action[..., 2]
    return rgb[:, ::-1], mask[:, ::-1], out


def mirror_top_bottom(rgb: np.ndarray, mask: np.ndarray, action: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """y -> H-1-y, theta -> -theta."""
    out = action.copy()
    out[..., 1] = mask.shape[0] - 1 - action[..., 1]
    out[..., 2] = -action[..., 2]
    return rgb[::-1], mask[::-1], out


def rotation_matrix(center_xy: tuple[float, float], angle_rad: float) -> np.ndarray:
    """2x3 affine turning the image by ``angle_rad`` about ``center_xy`` (from +x towards +y)."""
    # OpenCV's positive angle turns counter-clockwise on screen, i.e. from +x towards -y.
    return cv2.getRotationMatrix2D((float(center_xy[0]), float(center_xy[1])), -np.degrees(angle_rad), 1.0)


def rotate(
    rgb: np.ndarray, mask: np.ndarray, action: np.ndarray, angle_rad: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Turn the scene about the garment's centroid; None when that would lose the garment or a pull.

    The distance is unchanged (pixels are square).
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
    pulls = np.atleast_2d(action)
    xy = pulls[:, :2] @ M[:, :2].T + M[:, 2]
    xi, yi = np.round(xy[:, 0]).astype(int), np.round(xy[:, 1]).astype(int)
    inside = (xi >= 0) & (xi < W) & (yi >= 0) & (yi < H)
    if not inside.all() or not mask_r[yi, xi].all():
        return None
    out = pulls.copy()
    out[:, :2] = xy
    out[:, 2] = (pulls[:, 2] + angle_rad + np.pi) % (2 * np.pi) - np.pi
    return rgb_r, mask_r, out.reshape(action.shape).astype(action.dtype)


def augment(
    rgb: np.ndarray, mask: np.ndarray, action: np.ndarray, rng: np.random.Generator, rotations: bool = True
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A random mirror and (optionally) a random turn of one image with its pulls."""
    if rng.random() < 0.5:
        rgb, mask, action = mirror_left_right(rgb, mask, action)
    if rng.random() < 0.5:
        rgb, mask, action = mirror_top_bottom(rgb, mask, action)
    if rotations:
        # A few tries: with several pulls on one image, some turns drop one of them off the garment.
        for _ in range(3):
            turned = rotate(rgb, mask, action, rng.uniform(-np.pi, np.pi))
            if turned is not None:
                rgb, mask, action = turned
                break
    return np.ascontiguousarray(rgb), np.ascontiguousarray(mask), action
