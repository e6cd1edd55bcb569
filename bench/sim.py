"""Wall-time figures of the simulated cell on this machine."""

from __future__ import annotations

import functools
import multiprocessing as mp
import os
import statistics
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from mock_hardware.cell import SimCell, SimulationError
from mock_hardware.crumple import crumple
from mock_hardware.garments import catalogue_outline
from mock_hardware.pull import sim_pull
from mock_hardware.render import CellRenderer


def random_pull_on_garment(cell: SimCell, rng: np.random.Generator) -> tuple[np.ndarray, float, float]:
    """A pull starting on a random top-layer garment point, uniform direction."""
    verts = cell.vertices
    top = verts[verts[:, 2] >= np.percentile(verts[:, 2], 30)]
    start = top[rng.integers(len(top)), :2]
    return start, float(rng.uniform(-np.pi, np.pi)), float(rng.uniform(0.03, 0.2))


def labelled_samples(garment: str, vertices: int, samples: int, seed: int) -> dict[str, list[float]]:
    """Crumple once, then time restore + pull + settle + render + coverage per sample."""
    times: dict[str, list[float]] = {"crumple": [], "pull": [], "render": [], "coverage": [], "sample": [], "blow_ups": [],
                                     "refined": []}
    cell = SimCell(catalogue_outline(garment), target_vertices=vertices)
    rng = np.random.default_rng(seed)
    with CellRenderer(cell) as renderer:
        t = time.perf_counter()
        crumple(cell, "hard", seed)
        times["crumple"].append(time.perf_counter() - t)
        snap = cell.snapshot()
        renderer.rgb()  # first render compiles shaders; not a per-sample cost
        for _ in range(samples):
            t0 = time.perf_counter()
            cell.restore(snap)
            cov0 = cell.coverage()
            start, theta, dist = random_pull_on_garment(cell, rng)
            t1 = time.perf_counter()
            reruns = cell.fine_reruns
            try:
                sim_pull(cell, start, theta, dist)
            except SimulationError:
                times["blow_ups"].append(1.0)  # detected and skipped, as data generation does
                continue
            finally:
                if cell.fine_reruns > reruns:
                    times["refined"].append(1.0)  # run again at a finer step (mock_hardware/refine.py)
            t2 = time.perf_counter()
            renderer.rgb()
            renderer.garment_mask()
            t3 = time.perf_counter()
            _ = cell.coverage() - cov0
            t4 = time.perf_counter()
            times["pull"].append(t2 - t1)
            times["render"].append(t3 - t2)
            times["coverage"].append((t4 - t3) + (t1 - t0))
            times["sample"].append(t4 - t0)
    return times


def _worker(args: tuple[str, int, int, int]) -> tuple[int, float]:
    garment, vertices, samples, seed = args
    t = time.perf_counter()
    out = labelled_samples(garment, vertices, samples, seed)
    elapsed = time.perf_counter() - t - sum(out["crumple"])
    return samples, elapsed


@functools.cache
def _flat_cell() -> SimCell:
    """One flat tshirt per worker process, built once for all its timed runs."""
    return SimCell(catalogue_outline("tshirt"))


def _step_flat_cell(steps: int) -> float:
    """Seconds for ``steps`` MuJoCo steps of a flat tshirt: physics alone, no render, no Python work."""
    cell = _flat_cell()
    cell.reset()
    cell.step(10)
    t = time.perf_counter()
    cell.step(steps)
    return time.perf_counter() - t


def parallel_ceiling(workers: int, steps: int = 1000, repeats: int = 3) -> float:
    """How much faster ``workers`` processes of bare MuJoCo stepping finish than one, on this machine.

    The cell's own speed-up can be no better than this: on a VM whose
    vCPUs are hyperthreads of shared cores it is well under ``workers``.
    """
    ctx = mp.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        list(pool.map(_step_flat_cell, [10] * workers))  # start the processes before timing
        # Best of several for both, as this VM's speed wanders from minute to minute.
        one = min(pool.submit(_step_flat_cell, steps).result() for _ in range(repeats))
        together = min(max(pool.map(_step_flat_cell, [steps] * workers)) for _ in range(repeats))
    return workers * one / together


def run_benchmark(samples: int, garment: str, vertices: int, workers: int, echo: Callable[[str], None] = print) -> dict:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    t = labelled_samples(garment, vertices, samples, seed=0)
    med = {k: statistics.median(v) for k, v in t.items() if v and k not in ("blow_ups", "refined")}
    echo(f"simulated cell, {garment}, {vertices}-vertex target, one process, {samples} samples")
    echo(f"  crumple (hard)        {med['crumple']:.2f} s")
    if t["blow_ups"]:
        echo(f"  pulls skipped as solver blow-ups: {len(t['blow_ups'])}")
    echo(f"  pulls run again at a finer step: {len(t['refined'])} of {samples}")
    for key in ("pull", "render", "coverage", "sample"):
        vals = t[key]
        echo(f"  {key:<21} median {med[key] * 1000:7.1f} ms   min {min(vals) * 1000:7.1f}   max {max(vals) * 1000:7.1f}")
    result = {"median_s": med}
    if workers > 1:
        one_rate = samples / sum(t["sample"])
        # spawn, not fork: a forked child of a process holding an EGL context hangs.
        with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
            t0 = time.perf_counter()
            # Every worker does the same work as the single run, so the rates compare.
            runs = list(pool.map(_worker, [(garment, vertices, samples, 0) for _ in range(workers)]))
            wall = time.perf_counter() - t0
        total = sum(n for n, _ in runs)
        per_worker = [n / e for n, e in runs]
        rate = sum(per_worker)
        echo(f"  {workers} workers: {rate:.2f} samples/s (one worker {one_rate:.2f}); speed-up {rate / one_rate:.2f}x "
             f"({total} samples in {wall:.1f} s wall, crumpling included)")
        result["speedup"] = rate / one_rate
        ceiling = parallel_ceiling(workers)
        echo(f"  this machine's ceiling: {workers} processes of bare MuJoCo stepping run {ceiling:.2f}x one")
        result["ceiling"] = ceiling
    return result
