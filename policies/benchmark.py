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


def matmul_gflops(threads: int, n: int = 1024, repeats: int = 10) -> float:
    """The machine's float32 matrix-multiply rate: the practical ceiling for these networks."""
    torch.set_num_threads(threads)
    a, b = torch.randn(n, n), torch.randn(n, n)
    best = min(time_ms(lambda: a @ b, repeats)) / 1000.0
    return 2 * n**3 / best / 1e9


def bench_decision(name: str, policy, frame, mask, repeats: int, warmup: int = 3) -> DecisionBench:
    times = time_ms(lambda: policy.act(frame, mask, k=20), repeats, warmup)
    flops = None
    net = getattr(policy, "net", None)
    if net is not None and hasattr(policy, "network_input"):
        # Every image of a decision costs the same: count one, times the images (the spatial
        # action map's whole stack; four for a mirror-averaged action field).
        x = policy.network_input(frame.rgb)
        flops = network_flops(net, x[:1]) * len(x) * getattr(policy, "views", 1)
    return DecisionBench(name, statistics.median(times), float(np.percentile(times, 10)),
                         float(np.percentile(times, 90)), flops)
