"""A picture of what the action-field network predicts, for a person to look at.

Per scene: the image with the garment outline and the best pull, the score
map inside the garment, and the pull field (an arrow per few pixels, its
length the predicted distance).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from policies.network import ActionFieldNet


@torch.inference_mode()
def predict_maps(net: ActionFieldNet, rgb: np.ndarray) -> dict[str, np.ndarray]:
    """Maps for a batch of (N, H, W, 3) uint8 images at the network's resolution ((N, H, W, 4) with a target)."""
    was_training = net.training
    net.eval()
    device = next(net.parameters()).device
    x = torch.from_numpy(np.ascontiguousarray(rgb)).permute(0, 3, 1, 2).to(device)
    out = {k: v.float().cpu().numpy() for k, v in net(x).items()}
    net.train(was_training)
    return out


def edge_outwardness(maps: dict[str, np.ndarray], mask: np.ndarray, band_px: float = 4.0) -> float:
    """Mean cosine between the predicted pull and the outward direction, on the garment's rim.

    Outward means away from the mask's centroid. A diagnostic of whether the
    field has learned the basic structure of smoothing (in the training
    data an outward pull gains coverage three times as often as an inward
    one): a field that points one way everywhere scores near 0, a field
    pointing straight out 1. Not a training target.
    """
    import cv2

    values = []
    for i in range(len(mask)):
        m = mask[i].astype(bool)
        if not m.any():
            continue
        ys, xs = np.nonzero(m)
        cx, cy = xs.mean(), ys.mean()
        inner = cv2.distanceTransform(m.astype(np.uint8), cv2.DIST_L2, 5)
        yy, xx = np.nonzero(m & (inner <= band_px))
        radial = np.stack([xx - cx, yy - cy], 1)
        radial /= np.linalg.norm(radial, axis=1, keepdims=True) + 1e-9
        theta = np.arctan2(maps["sin"][i][yy, xx], maps["cos"][i][yy, xx])
        values.append(float((radial[:, 0] * np.cos(theta) + radial[:, 1] * np.sin(theta)).mean()))
    return float(np.mean(values)) if values else float("nan")


def write_map_figure(net: ActionFieldNet, rgb: np.ndarray, mask: np.ndarray, path: Path, title: str = "") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    maps = predict_maps(net, rgb)
    n = len(rgb)
    fig, axes = plt.subplots(n, 3, figsize=(11, 2.7 * n), squeeze=False)
    step = 4
    for i in range(n):
        m = mask[i].astype(bool)
        score = np.where(m, maps["score"][i], np.nan)
        theta = np.arctan2(maps["sin"][i], maps["cos"][i])
        dist = maps["distance_px"][i]
        r, c = np.unravel_index(np.nanargmax(score), score.shape) if m.any() else (0, 0)
        ax = axes[i, 0]
        ax.imshow(rgb[i][..., :3])
        ax.contour(m, levels=[0.5], colors="yellow", linewidths=0.7)
        if rgb.shape[-1] == 4:  # a target-conditioned network's input: the target's outline too
            ax.contour(rgb[i][..., 3] > 127, levels=[0.5], colors="cyan", linewidths=0.7)
        ax.arrow(c, r, dist[r, c] * np.cos(theta[r, c]), dist[r, c] * np.sin(theta[r, c]), color="red", width=0.8,
                 length_includes_head=True)
        ax.set_title("image, best pull" if i == 0 else "")
        ax = axes[i, 1]
        im = ax.imshow(score, cmap="viridis")
        fig.colorbar(im, ax=ax, fraction=0.035)
        ax.set_title("score in the garment" if i == 0 else "")
        ax = axes[i, 2]
        ax.imshow(m, cmap="gray", alpha=0.4)
        ys, xs = np.mgrid[0 : m.shape[0] : step, 0 : m.shape[1] : step]
        keep = m[ys, xs]
        u = (dist * np.cos(theta))[ys, xs][keep]
        v = (dist * np.sin(theta))[ys, xs][keep]
        ax.quiver(xs[keep], ys[keep], u, v, angles="xy", scale_units="xy", scale=1.0, width=0.004, color="tab:red")
        ax.set_xlim(0, m.shape[1])
        ax.set_ylim(m.shape[0], 0)
        ax.set_title("pull field (length = distance)" if i == 0 else "")
        for ax in axes[i]:
            ax.set_xticks([])
            ax.set_yticks([])
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
