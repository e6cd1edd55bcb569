"""Pictures for people: RGB, depth and mask side by side, pull arrows."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from drivers.types import Frame


def depth_to_rgb(depth_m: np.ndarray) -> np.ndarray:
    """Colour-map depth so that height differences of a few cm are visible."""
    valid = depth_m > 0
    if not valid.any():
        return np.zeros((*depth_m.shape, 3), np.uint8)
    far = float(np.percentile(depth_m[valid], 99))
    near = far - 0.08  # 8 cm of relief covers a crumpled garment
    scaled = np.clip((far - depth_m) / (far - near), 0, 1)
    coloured = cv2.applyColorMap((scaled * 255).astype(np.uint8), cv2.COLORMAP_VIRIDIS)
    coloured[~valid] = 0
    return cv2.cvtColor(coloured, cv2.COLOR_BGR2RGB)


def frame_panel(frame: Frame, mask: np.ndarray, caption: str = "") -> np.ndarray:
    panel = np.concatenate([frame.rgb, depth_to_rgb(frame.depth_m), np.dstack([mask.astype(np.uint8) * 255] * 3)], axis=1)
    if caption:
        cv2.putText(panel, caption, (10, 28), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (255, 255, 255), 3, cv2.LINE_AA)
        cv2.putText(panel, caption, (10, 28), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (0, 0, 0), 1, cv2.LINE_AA)
    return panel


def draw_pull(rgb: np.ndarray, x_px: float, y_px: float, theta_rad: float, distance_px: float) -> np.ndarray:
    out = rgb.copy()
    start = (int(round(x_px)), int(round(y_px)))
    end = (int(round(x_px + distance_px * np.cos(theta_rad))), int(round(y_px + distance_px * np.sin(theta_rad))))
    cv2.arrowedLine(out, start, end, (255, 40, 40), 3, tipLength=0.2)
    cv2.circle(out, start, 6, (255, 220, 0), -1)
    return out


def save_rgb(path: Path, rgb: np.ndarray) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
        raise OSError(f"could not write {path}; check the folder exists and the extension is .png or .jpg")
