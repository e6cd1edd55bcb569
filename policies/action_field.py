"""ActionFieldPolicy: one forward pass gives every garment pixel a pull.

By default the pass holds the image and its three mirror images (left-right,
top-bottom, both) as one batch, and the four fields, mirrored back, are
averaged. Training mirrors every image at random, so the physics the network
should learn is symmetric under these mirrors, but a network trained on a few
thousand pulls is not: its field leans one way over the whole garment. The
average removes that lean (rim outwardness 0.60 -> 0.91 for the session-4
model, 0.90 -> 0.98 for the session-5 one; ``bench/field_outwardness.py``
gives the plain figure). ``mirror_average=False`` is the plain one-image pass
of the paper (policy name ``action_field_single``).
"""

from __future__ import annotations

import copy
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from calibration.plane import TablePlane, height_map
from drivers.errors import PolicyError
from drivers.types import Frame, PullAction
from policies.base import ActionField, PolicyDecision, check_length_scale, top_k_in_mask
from policies.checkpoint import load_checkpoint
from policies.geometry import PolicyImageSpec
from policies.inference import make_runner
from policies.registry import policy_kind
from policies.network import ActionFieldNet, fold_batch_norm, height_channel

DEFAULT_CHECKPOINT = policy_kind("action_field").default_checkpoint


class ActionFieldPolicy:
    def __init__(self, net: ActionFieldNet, threads: int | None = None, mirror_average: bool = True,
                 backend: str = "torch", checkpoint: Path | None = None, precision: str = "auto",
                 length_scale: float = 1.0, score_blur_px: float = 0.0) -> None:
        # Its own copy with the batch norms folded into the convolutions (the
        # same maps to 1e-4, one pass over the data fewer a layer), laid out
        # channels-last, which runs the convolutions ~10 % faster on the CPU.
        self.net = copy.deepcopy(net).eval()
        fold_batch_norm(self.net)
        self.net = self.net.to(memory_format=torch.channels_last)
        self.spec = PolicyImageSpec(net.config.width, net.config.height)
        # A target-conditioned network (alignment to any target) takes the target mask as a fourth channel.
        self.conditioned = net.config.target_input
        self.target: np.ndarray | None = None  # at the policy's resolution
        # A model that reads the cloth's height needs the table, where the camera's depth is measured from.
        self.reads_height = net.config.height_input
        self.table: tuple[np.ndarray, TablePlane] | None = None
        self.mirror_average = mirror_average
        # Every pull's length times this, kept inside what the distance head can say (docs/expert_data.md).
        self.length_scale = check_length_scale(length_scale)
        # An experiment's option: the score map blurred over the garment (Gaussian sigma, policy pixels) before the
        # picks, the centre of a region that scores high rather than one pixel's peak. Measured level in smoothing and
        # worse in alignment (docs/expert_data.md, "A blurred score?"), so every policy runs 0: the network's own map.
        self.score_blur_px = check_score_blur(score_blur_px)
        self.name = "action_field" if mirror_average else "action_field_single"
        if threads is not None:
            torch.set_num_threads(threads)
        # torch, or OpenVINO (bf16 on AMX) converted from this folded copy (policies/inference.py). The mirror
        # average is part of the graph the runner runs: one image in, averaged maps out, the flips and the mean
        # computed by the runtime rather than by numpy around it.
        graph = MirrorAveraged(self.net) if mirror_average else self.net
        self.runner = make_runner(graph, backend, checkpoint, threads, precision,
                                  variant="mirror4" if mirror_average else "")
        self.backend = self.runner.backend
        if self.backend == "openvino":  # compile now, not in the first decision of a trial
            self.runner(np.zeros((1, net.config.in_channels, self.spec.height, self.spec.width), np.uint8))

    @property
    def views(self) -> int:
        """Images the network runs per decision (the mirrors are made inside the graph)."""
        return 4 if self.mirror_average else 1

    @classmethod
    def from_checkpoint(cls, path: Path = DEFAULT_CHECKPOINT, threads: int | None = None,
                        mirror_average: bool = True, backend: str = "torch",
                        precision: str = "auto", length_scale: float = 1.0,
                        score_blur_px: float = 0.0) -> "ActionFieldPolicy":
        net, _ = load_checkpoint(path, kind="action_field")
        return cls(net, threads, mirror_average, backend, path, precision, length_scale, score_blur_px)

    def set_target(self, target_mask: np.ndarray) -> None:
        """The alignment target, a mask of the frame's size; a fixed-target network keeps it and is not told."""
        self.target = self.spec.resize_mask(np.asarray(target_mask, bool))

    def set_table(self, T_base_camera: np.ndarray, plane: TablePlane) -> None:
        """The camera's pose and the table plane (base frame): what the cloth's height is measured from."""
        self.table = (np.asarray(T_base_camera, float), plane)

    def height_of(self, frame: Frame) -> np.ndarray | None:
        """The cloth's height above the table at the policy's resolution, for a model that reads it."""
        if not self.reads_height:
            return None
        if self.table is None:
            raise PolicyError("this action field reads the cloth's height above the table: tell it the table "
                              "(set_table; a trial does it from the cell's calibration)")
        return self.spec.resize_height(height_map(frame.depth_m, frame.intrinsics, *self.table))

    def network_input(self, rgb: np.ndarray, height_m: np.ndarray | None = None) -> np.ndarray:
        """(1, C, H, W) uint8: the image at the network's resolution, then for a model that reads them the
        height channel (from ``height_m``, metres above the table) and the target mask (0 or 255)."""
        image = self.spec.resize_rgb(rgb)
        if self.reads_height:
            if height_m is None:
                raise PolicyError("this action field reads the cloth's height: give it the frame's height map")
            image = np.concatenate([image, height_channel(self.spec.resize_height(height_m))[..., None]], axis=-1)
        if self.conditioned:
            if self.target is None:
                raise PolicyError("this action field aligns to a target it is given (a target-conditioned model): "
                                  "run it with --task align")
            image = np.concatenate([image, (self.target * 255).astype(np.uint8)[..., None]], axis=-1)
        return np.ascontiguousarray(image.transpose(2, 0, 1)[None])

    def maps(self, rgb: np.ndarray, height_m: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """The maps at the policy's resolution (mirror-averaged unless turned off)."""
        return {k: v[0] for k, v in self.runner(self.network_input(rgb, height_m)).items()}

    def act(self, frame: Frame, mask: np.ndarray, k: int = 5) -> PolicyDecision:
        t0 = time.perf_counter()
        if not mask.any():
            raise PolicyError("the garment mask is empty: no garment in view, nothing to pull")
        maps = self.maps(frame.rgb, self.height_of(frame))
        if self.length_scale != 1.0:
            lo, hi = self.spec.d_range_px
            maps["distance_px"] = np.clip(maps["distance_px"] * self.length_scale, lo, hi)
        small_mask = self.spec.resize_mask(mask) & mask_inside(mask, self.spec)
        if not small_mask.any():
            small_mask = self.spec.resize_mask(mask)
        if self.score_blur_px > 0:
            maps["score"] = blurred_within(maps["score"], small_mask, self.score_blur_px)
        theta = np.arctan2(maps["sin"], maps["cos"])
        H, W = mask.shape
        sx, sy = W / self.spec.width, H / self.spec.height
        candidates = [
            PullAction(
                (c + 0.5) * sx - 0.5, (r + 0.5) * sy - 0.5, float(theta[r, c]),
                # theta is measured in the image; with sx == sy the length scales uniformly.
                float(maps["distance_px"][r, c] * np.hypot(sx * np.cos(theta[r, c]), sy * np.sin(theta[r, c]))),
                float(maps["score"][r, c]),
            )
            for r, c in top_k_in_mask(maps["score"], small_mask, k)
        ]
        fld = FrameField(maps["score"], theta.astype(np.float32), maps["distance_px"] * sx, (H, W))
        return PolicyDecision(candidates[0], candidates, fld, time.perf_counter() - t0)


class FrameField(ActionField):
    """The field at the frame's resolution, upsampled from the policy's maps only when someone looks.

    A decision needs only the picks; the full-size maps are for display (Rerun), and
    upsampling them cost a fifth of a one-image decision.
    """

    def __init__(self, score: np.ndarray, theta_rad: np.ndarray, distance_px: np.ndarray,
                 frame_shape: tuple[int, int]) -> None:
        object.__setattr__(self, "_small", (score, theta_rad, distance_px))
        object.__setattr__(self, "_size", (frame_shape[1], frame_shape[0]))
        object.__setattr__(self, "_full", None)

    def _upsampled(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self._full is None:
            score, theta, distance = self._small
            full = (cv2.resize(score, self._size, interpolation=cv2.INTER_LINEAR),
                    cv2.resize(theta, self._size, interpolation=cv2.INTER_NEAREST),
                    cv2.resize(distance, self._size, interpolation=cv2.INTER_LINEAR))
            object.__setattr__(self, "_full", full)
        return self._full

    @property
    def score(self) -> np.ndarray:  # type: ignore[override]
        return self._upsampled()[0]

    @property
    def theta_rad(self) -> np.ndarray:  # type: ignore[override]
        return self._upsampled()[1]

    @property
    def distance_px(self) -> np.ndarray:  # type: ignore[override]
        return self._upsampled()[2]


class MirrorAveraged(torch.nn.Module):
    """The network on (image, left-right, top-bottom, both mirrors) as one batch of four, each map mirrored
    back and the four averaged, as one module: (1, 3, H, W) uint8 in, (1, H, W) maps out. The same sums as
    ``mirror_mean``, in the graph a runtime compiles."""

    def __init__(self, net: torch.nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, rgb_uint8: torch.Tensor) -> dict[str, torch.Tensor]:
        views = torch.cat([rgb_uint8, rgb_uint8.flip(-1), rgb_uint8.flip(-2), rgb_uint8.flip(-2, -1)])
        out = {}
        for key, m in self.net(views).items():
            # A pull mirrored left-right has its cos negated, top-bottom its sin.
            lr = -1.0 if key == "cos" else 1.0
            tb = -1.0 if key == "sin" else 1.0
            out[key] = ((m[0] + lr * m[1].flip(-1) + tb * m[2].flip(-2) + lr * tb * m[3].flip(-2, -1)) / 4.0)[None]
        return out


def mirror_mean(maps: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Average the maps of (image, left-right, top-bottom, both mirrors), each mirrored back.

    A pull mirrored left-right turns theta into pi - theta (cos changes sign),
    top-bottom into -theta (sin changes sign).
    """
    flips = ((False, False), (True, False), (False, True), (True, True))  # (left-right, top-bottom)
    out = {}
    for key, stack in maps.items():
        views = []
        for (lr, tb), view in zip(flips, stack):
            if lr:
                view = view[..., ::-1] * (-1.0 if key == "cos" else 1.0)
            if tb:
                view = view[..., ::-1, :] * (-1.0 if key == "sin" else 1.0)
            views.append(view)
        out[key] = np.mean(views, axis=0).astype(stack.dtype)
    return out


def check_score_blur(sigma_px: float) -> float:
    """A score blur (Gaussian sigma, policy pixels), checked."""
    if not 0.0 <= sigma_px <= 8.0:
        raise PolicyError(f"score blur {sigma_px} px is outside 0-8: give a sigma such as 1.5 (0: no blur)")
    return float(sigma_px)


def blurred_within(score: np.ndarray, mask: np.ndarray, sigma_px: float) -> np.ndarray:
    """``score`` blurred by a Gaussian over the ``mask`` pixels only (normalised convolution: the table's
    scores never leak in); outside the mask the map is left as it was."""
    def blur(image: np.ndarray) -> np.ndarray:
        return cv2.GaussianBlur(image, (0, 0), sigma_px, borderType=cv2.BORDER_REPLICATE)

    weight = mask.astype(np.float32)
    inside = blur(score.astype(np.float32) * weight) / np.maximum(blur(weight), 1e-6)
    return np.where(mask, inside, score).astype(np.float32)


def mask_inside(mask: np.ndarray, spec: PolicyImageSpec) -> np.ndarray:
    """Policy pixels whose whole footprint in the frame is garment (a safe start)."""
    eroded = cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8))
    return spec.resize_mask(eroded.astype(bool))
