"""Decision time, FLOPs and achieved FLOP rate of the policies on this machine."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch


@dataclass
class DecisionBench:
    name: str
    median_ms: float
    p10_ms: float
    p90_ms: float
    flops: float | None  # one decision's network FLOPs (None: no network)

    def gflops_per_s(self) -> float | None:
        return None if self.flops is None else self.flops / (self.median_ms / 1000.0) / 1e9


def time_ms(fn: Callable[[], object], repeats: int, warmup: int = 3) -> list[float]:
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t0) * 1000.0)
    return out


def network_flops(net: torch.nn.Module, x: torch.Tensor) -> float:
    from torch.utils.flop_counter import FlopCounterMode

    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        net(x)
    return float(counter.get_total_flops())


def matmul_gflops(threads: int, n: int = 1024, repeats: int = 10, dtype: torch.dtype = torch.float32) -> float:
    """The machine's matrix-multiply rate in ``dtype``: the practical ceiling for these networks
    (bf16 runs on the AMX units where the CPU has them)."""
    torch.set_num_threads(threads)
    a, b = torch.randn(n, n, dtype=dtype), torch.randn(n, n, dtype=dtype)
    best = min(time_ms(lambda: a @ b, repeats)) / 1000.0
    return 2 * n**3 / best / 1e9


def network_input_of(policy, frame) -> np.ndarray:
    """The network's input for ``frame``; a model that reads the cloth's height gets it too."""
    height = policy.height_of(frame) if hasattr(policy, "height_of") else None
    return policy.network_input(frame.rgb) if height is None else policy.network_input(frame.rgb, height)


def bench_decision(name: str, policy, frame, mask, repeats: int, warmup: int = 3) -> DecisionBench:
    times = time_ms(lambda: policy.act(frame, mask, k=20), repeats, warmup)
    flops = None
    net = getattr(policy, "net", None)
    if net is not None and hasattr(policy, "network_input"):
        # Every image of a decision costs the same: count one, times the images (the spatial
        # action map's whole stack; four for a mirror-averaged action field, mirrored inside its graph).
        x = torch.as_tensor(np.ascontiguousarray(network_input_of(policy, frame)))
        flops = network_flops(net, x[:1]) * getattr(policy, "views", len(x))
    return DecisionBench(name, statistics.median(times), float(np.percentile(times, 10)),
                         float(np.percentile(times, 90)), flops)


def network_share_ms(policy, frame, repeats: int) -> float:
    """Median time of the network pass alone in one decision (the rest is pre- and post-processing)."""
    x = network_input_of(policy, frame)
    if isinstance(x, torch.Tensor):
        x = x.contiguous().numpy()
    batch = getattr(policy, "batch", len(x))
    return statistics.median(time_ms(lambda: [policy.runner(x[i : i + batch]) for i in range(0, len(x), batch)],
                                     repeats))


@dataclass
class Agreement:
    """How far one backend's chosen pulls lie from torch fp32's on the same images."""

    images: int
    same_pixel: float  # share of images with the same start pixel
    median_px: float
    p90_px: float
    median_angle_deg: float
    labelled: int  # images where both chosen pulls are labelled in the store
    gain_torch: float
    gain_other: float


def decision_agreement(reference, other, rgb: np.ndarray, mask: np.ndarray,
                       labels: list[dict[tuple[int, int], float]] | None = None,
                       heights_m: np.ndarray | None = None) -> Agreement:
    """Chosen pulls of ``other`` against ``reference`` on policy-resolution images.

    ``labels`` maps, per image, a labelled pull's start pixel (col, row) to its true gain; where
    both chosen pulls start on a labelled pixel their gains are compared. ``heights_m``: the images'
    heights above the table, for models that read them (a store made with --heights).
    """
    from calibration.plane import TablePlane
    from drivers.types import CameraIntrinsics, Frame
    from policies.base import tell_table

    h, w = mask.shape[1:]
    intr = CameraIntrinsics(w, h, float(w), float(w), w / 2, h / 2)
    # A camera looking straight down from 1 m: its depth is 1 m less the height at every pixel.
    T_base_camera = np.diag([1.0, -1.0, -1.0, 1.0])
    T_base_camera[2, 3] = 1.0
    for policy in (reference, other):
        tell_table(policy, T_base_camera, TablePlane())
    dist, angle, gains = [], [], []
    for i in range(len(rgb)):
        height = np.zeros((h, w), np.float32) if heights_m is None else heights_m[i]
        frame = Frame(np.ascontiguousarray(rgb[i]), (1.0 - height).astype(np.float32), intr, 0.0)
        a = reference.act(frame, mask[i], k=1).action
        b = other.act(frame, mask[i], k=1).action
        dist.append(float(np.hypot(a.x_px - b.x_px, a.y_px - b.y_px)))
        angle.append(float(np.degrees(abs(np.angle(np.exp(1j * (a.theta_rad - b.theta_rad)))))))
        if labels is not None:
            ka, kb = (round(a.x_px), round(a.y_px)), (round(b.x_px), round(b.y_px))
            if ka in labels[i] and kb in labels[i]:
                gains.append((labels[i][ka], labels[i][kb]))
    d = np.asarray(dist)
    g = np.asarray(gains).reshape(-1, 2)
    return Agreement(len(d), float(np.mean(d < 0.5)), float(np.median(d)), float(np.percentile(d, 90)),
                     float(np.median(angle)), len(g), float(g[:, 0].mean()) if len(g) else float("nan"),
                     float(g[:, 1].mean()) if len(g) else float("nan"))
