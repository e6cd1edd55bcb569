"""The spatial-action-map baseline (FlingBot / Cloth Funnels style).

The image is rotated and scaled into a stack of copies; one value network
scores every pixel of every copy; the arg-max over the stack gives the
start pixel (mapped back to the image), the direction (the copy's
rotation: in every copy the pull points along +x) and the distance (a base
length times the copy's scale). The network is the action field's
backbone and decoder with a single value head, at the same input
resolution, so speed and quality compare fairly.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from pathlib import Path

from drivers.errors import PolicyError
from drivers.types import Frame, PullAction
from policies.base import PolicyDecision, top_k_in_mask
from policies.geometry import PolicyImageSpec
from policies.registry import policy_kind
from policies.network import IMAGENET_MEAN, IMAGENET_STD, NetworkConfig, ProgressiveDecoder, ResNet18Encoder


DEFAULT_SAM_CHECKPOINT = policy_kind("spatial_action_map").default_checkpoint


@dataclass(frozen=True)
class StackConfig:
    rotations: int = 16  # over 360 degrees
    scales: tuple[float, ...] = (1.0, 1.5, 2.0, 2.5, 3.0)
    base_distance_px: float = 10.0  # at the 128 px width: 10 cm on the table
    # The copy of scale s shows the image shrunk by s: a pull of base_distance_px along the copy's +x is one of
    # base_distance_px * s in the image, and the whole garment stays in every copy. Checkpoints made before
    # Dec 17 magnified the image by s instead (zoom_out false): a copy of scale 2 or more cut off a garment's
    # edge, where pulls start, and 35 % of the expert store's pulls fell outside their copy.
    zoom_out: bool = True

    @classmethod
    def from_checkpoint(cls, stack: dict) -> "StackConfig":
        """The stack a checkpoint's ``extra["stack"]`` records; one that records none predates zoom_out."""
        if not stack:
            return cls(zoom_out=False)
        return cls(stack["rotations"], tuple(stack["scales"]), stack["base_distance_px"], stack.get("zoom_out", False))

    @classmethod
    def cloth_funnels(cls) -> "StackConfig":
        return cls()

    @classmethod
    def flingbot(cls) -> "StackConfig":
        return cls(rotations=12, scales=tuple(float(s) for s in np.linspace(1.0, 2.75, 8)))

    @property
    def angles_rad(self) -> np.ndarray:
        return np.arange(self.rotations) * 2 * np.pi / self.rotations

    @property
    def size(self) -> int:
        return self.rotations * len(self.scales)

    def span(self, k: int) -> float:
        """Image pixels that one pixel of a copy of scale index ``k`` spans."""
        return self.scales[k] if self.zoom_out else 1.0 / self.scales[k]

    def nearest(self, theta_rad: float, distance_px: float) -> tuple[int, int]:
        """The copy (rotation index, scale index) a labelled pull belongs to."""
        r = int(round((theta_rad % (2 * np.pi)) / (2 * np.pi / self.rotations))) % self.rotations
        s = int(np.argmin(np.abs(np.asarray(self.scales) * self.base_distance_px - distance_px)))
        return r, s


def _pixel_affine(angle: float, span: float) -> np.ndarray:
    """M: offsets from the centre in a copy -> offsets in the image. Copy +x is image direction ``angle``;
    one copy pixel spans ``span`` image pixels (``StackConfig.span``)."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]]) * span


def stack_grid(config: StackConfig, width: int, height: int, pairs: list[tuple[int, int]] | None = None) -> torch.Tensor:
    """affine_grid thetas (N, 2, 3) for each (rotation, scale) copy, normalised coordinates."""
    pairs = pairs if pairs is not None else [(r, k) for r in range(config.rotations) for k in range(len(config.scales))]
    N = np.diag([2.0 / width, 2.0 / height])
    thetas = []
    for r, k in pairs:
        M = _pixel_affine(float(config.angles_rad[r]), config.span(k))
        A = N @ M @ np.linalg.inv(N)
        thetas.append(np.hstack([A, np.zeros((2, 1))]))
    return torch.tensor(np.array(thetas), dtype=torch.float32)


def transform_stack(images: torch.Tensor, thetas: torch.Tensor, mode: str = "bilinear") -> torch.Tensor:
    """images (N, C, H, W) sampled through each copy's transform."""
    grid = F.affine_grid(thetas, list(images.shape), align_corners=False)
    return F.grid_sample(images, grid, mode=mode, padding_mode="zeros", align_corners=False)


def copy_to_image_px(u: float, v: float, angle: float, span: float, width: int, height: int) -> tuple[float, float]:
    cx, cy = (width - 1) / 2, (height - 1) / 2
    dx, dy = _pixel_affine(angle, span) @ np.array([u - cx, v - cy])
    return cx + dx, cy + dy


def image_to_copy_px(x: float, y: float, angle: float, span: float, width: int, height: int) -> tuple[float, float]:
    cx, cy = (width - 1) / 2, (height - 1) / 2
    du, dv = np.linalg.inv(_pixel_affine(angle, span)) @ np.array([x - cx, y - cy])
    return cx + du, cy + dv


class SpatialActionMapNet(nn.Module):
    """ResNet-18 encoder + progressive decoder + one value map."""

    def __init__(self, config: NetworkConfig = NetworkConfig()) -> None:
        super().__init__()
        self.config = config
        self.encoder = ResNet18Encoder()
        self.decoder = ProgressiveDecoder(config.decoder_channels)
        c = self.decoder.out_channels
        self.value = nn.Sequential(nn.Conv2d(c, c, 3, padding=1), nn.ReLU(inplace=True), nn.Conv2d(c, 1, 1))
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1) * 255.0, persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1) * 255.0, persistent=False)

    def forward(self, rgb: torch.Tensor) -> torch.Tensor:
        """(N, 3, H, W) values 0..255 -> (N, H, W) values."""
        x = (rgb.float() - self.mean) / self.std
        return self.value(self.decoder(self.encoder(x), x))[:, 0]


def spatial_action_map_loss(net: SpatialActionMapNet, rgb: torch.Tensor, mask: torch.Tensor, action: torch.Tensor,
                            label: torch.Tensor, config: StackConfig, lambda_b: float = 0.001) -> dict[str, torch.Tensor]:
    """Each sample through the copy of its own pull: value at the pull's pixel -> label, background -> -1.

    A pull whose start lies outside its copy (a turned copy's corners) trains only the background term: its
    label belongs to no pixel the network sees there.
    """
    H, W = mask.shape[-2:]
    pairs = [config.nearest(float(a[2]), float(a[3])) for a in action]
    thetas = stack_grid(config, W, H, pairs).to(rgb.device)
    copies = transform_stack(rgb.float(), thetas)
    copy_mask = transform_stack(mask[:, None].float(), thetas, mode="nearest")[:, 0] > 0.5
    values = net(copies)
    rows, cols, inside = [], [], []
    for a, (r, k) in zip(action, pairs):
        u, v = image_to_copy_px(float(a[0]), float(a[1]), float(config.angles_rad[r]), config.span(k), W, H)
        row, col = int(round(v)), int(round(u))
        inside.append(0 <= row < H and 0 <= col < W)
        rows.append(min(max(row, 0), H - 1))
        cols.append(min(max(col, 0), W - 1))
    seen = torch.tensor(inside, device=values.device)
    at_action = values[torch.arange(len(rows), device=values.device), torch.tensor(rows, device=values.device),
                       torch.tensor(cols, device=values.device)]
    l_a = F.smooth_l1_loss(at_action[seen], label[seen]) if seen.any() else values.sum() * 0
    background = ~copy_mask
    l_b = F.smooth_l1_loss(values[background], torch.full_like(values[background], -1.0)) if background.any() else values.sum() * 0
    return {"L_a": l_a, "L_b": l_b, "total": l_a + lambda_b * l_b}


class SpatialActionMapPolicy:
    name = "spatial_action_map"

    def __init__(self, net: SpatialActionMapNet, stack: StackConfig = StackConfig(), batch: int = 16,
                 backend: str = "torch", checkpoint: Path | None = None, precision: str = "auto") -> None:
        from policies.inference import make_runner

        self.net = net.eval().to(memory_format=torch.channels_last)
        self.runner = make_runner(self.net, backend, checkpoint, precision=precision)
        self.backend = self.runner.backend
        self.stack = stack
        self.spec = PolicyImageSpec(net.config.width, net.config.height)
        self.batch = batch
        self._thetas = stack_grid(stack, self.spec.width, self.spec.height)

    def network_input(self, rgb: np.ndarray, thetas: torch.Tensor | None = None) -> torch.Tensor:
        """The copies of the image the network sees: the whole stack, or those of ``thetas`` (``stack_grid``)."""
        thetas = self._thetas if thetas is None else thetas
        small = torch.from_numpy(np.ascontiguousarray(self.spec.resize_rgb(rgb))).permute(2, 0, 1)[None].float()
        return transform_stack(small.expand(len(thetas), -1, -1, -1), thetas).contiguous(
            memory_format=torch.channels_last)

    def _values(self, copies: torch.Tensor) -> np.ndarray:
        stack = copies.contiguous().numpy()
        return np.concatenate([self.runner(stack[i : i + self.batch]) for i in range(0, len(stack), self.batch)])

    @torch.inference_mode()
    def act(self, frame: Frame, mask: np.ndarray, k: int = 5) -> PolicyDecision:
        t0 = time.perf_counter()
        if not mask.any():
            raise PolicyError("the garment mask is empty: no garment in view, nothing to pull")
        copies = self.network_input(frame.rgb)
        small_mask = torch.from_numpy(self.spec.resize_mask(mask))[None, None].float()
        copy_masks = transform_stack(small_mask.expand(self.stack.size, -1, -1, -1), self._thetas, mode="nearest")[:, 0] > 0.5
        values = np.where(copy_masks.numpy(), self._values(copies), -np.inf)
        n_scales = len(self.stack.scales)
        # Best pixel of each copy, then the best copies: candidates across directions and lengths.
        best = values.reshape(len(values), -1).max(axis=1)
        order = np.argsort(best)[::-1]
        H, W = mask.shape
        sx, sy = W / self.spec.width, H / self.spec.height
        candidates = []
        for i in order[: max(k, 1)]:
            if not np.isfinite(best[i]):
                break
            r, s = divmod(int(i), n_scales)
            (row, col), = top_k_in_mask(values[i], copy_masks[i].numpy(), 1)
            angle, scale = float(self.stack.angles_rad[r]), self.stack.scales[s]
            x, y = copy_to_image_px(col, row, angle, self.stack.span(s), self.spec.width, self.spec.height)
            theta = math.atan2(math.sin(angle), math.cos(angle))
            d = self.stack.base_distance_px * scale * math.hypot(sx * math.cos(theta), sy * math.sin(theta))
            candidates.append(PullAction((x + 0.5) * sx - 0.5, (y + 0.5) * sy - 0.5, theta, d, float(best[i])))
        if not candidates:
            raise PolicyError("no copy of the image shows the garment; nothing to pull")
        return PolicyDecision(candidates[0], candidates, None, time.perf_counter() - t0)

    @torch.inference_mode()
    def values_of(self, frame: Frame, pulls: list[PullAction]) -> np.ndarray:
        """The network's value of given pulls (camera pixels): each at its pixel of the copy it belongs to, as
        training reads a labelled pull (``spatial_action_map_loss``); NaN for a pull outside its copy."""
        H, W = frame.rgb.shape[:2]
        sx, sy = W / self.spec.width, H / self.spec.height
        small = [((p.x_px + 0.5) / sx - 0.5, (p.y_px + 0.5) / sy - 0.5, p.theta_rad,
                  p.distance_px / math.hypot(sx * math.cos(p.theta_rad), sy * math.sin(p.theta_rad))) for p in pulls]
        pairs = [self.stack.nearest(a[2], a[3]) for a in small]
        thetas = stack_grid(self.stack, self.spec.width, self.spec.height, pairs)
        values = self._values(self.network_input(frame.rgb, thetas))
        out = np.full(len(pulls), np.nan)
        for i, (a, (r, k)) in enumerate(zip(small, pairs)):
            u, v = image_to_copy_px(a[0], a[1], float(self.stack.angles_rad[r]), self.stack.span(k),
                                    self.spec.width, self.spec.height)
            row, col = int(round(v)), int(round(u))
            if 0 <= row < self.spec.height and 0 <= col < self.spec.width:
                out[i] = values[i, row, col]
        return out


def load_sam_checkpoint(path: Path, backend: str = "torch") -> SpatialActionMapPolicy:
    from policies.checkpoint import load_checkpoint

    net, payload = load_checkpoint(path, kind="spatial_action_map")
    config = StackConfig.from_checkpoint(payload["extra"].get("stack", {}))
    return SpatialActionMapPolicy(net, config, backend=backend, checkpoint=path)
