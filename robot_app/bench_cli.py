"""``robot-app bench``: benchmarks that print figures."""

from __future__ import annotations

import statistics
from pathlib import Path
from typing import Annotated, Optional

import numpy as np
import typer

from drivers.errors import ConfigError, RobotAppError
from robot_app.cli_options import GarmentOpt, VerticesOpt

bench_app = typer.Typer(help="Benchmarks that print figures.", no_args_is_help=True)
@bench_app.command("sim")
def bench_sim(
    samples: Annotated[int, typer.Option(help="Labelled samples per worker.", min=1)] = 10,
    garment: GarmentOpt = "long_sleeve",
    vertices: VerticesOpt = 400,
    workers: Annotated[int, typer.Option(help="Also time this many parallel workers (0: skip).", min=0)] = 2,
) -> None:
    """Time crumpling, pulls, renders and labelled samples on this machine."""
    from bench.sim import run_benchmark

    run_benchmark(samples=samples, garment=garment, vertices=vertices, workers=workers, echo=typer.echo)


@bench_app.command("kinematics")
def bench_kinematics(
    model: Annotated[str, typer.Option(help="ur3e, ur5e, ur10e or ur16e.")] = "ur10e",
    pulls: Annotated[int, typer.Option(help="Random pulls to check.", min=1)] = 50,
) -> None:
    """Time the reachability check of one pull (its four poses) in milliseconds."""
    import statistics
    import time

    from drivers.types import PullCommand
    from drivers.ur_arm import URArm, Workspace
    from mock_hardware.ur_standin import standin_config

    arm = URArm(standin_config(model=model, workspace=Workspace((-2, -2, -1), (2, 2, 2))), interfaces=None)
    rng = np.random.default_rng(0)
    times, refused = [], 0
    for _ in range(pulls):
        start = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-1.0, -0.3), 0.0])
        theta = rng.uniform(-np.pi, np.pi)
        cmd = PullCommand(start, np.array([np.cos(theta), np.sin(theta), 0.0]), rng.uniform(0.03, 0.3), 3.0)
        t = time.perf_counter()
        try:
            arm.plan_pull(cmd)
        except RobotAppError:
            refused += 1
        times.append((time.perf_counter() - t) * 1000)
    typer.echo(f"{model}: reachability of one pull (4 poses, IK each): median {statistics.median(times):.1f} ms, "
               f"max {max(times):.1f} ms over {pulls} pulls ({refused} refused)")


@bench_app.command("policy")
def bench_policy(
    checkpoint: Annotated[Optional[Path], typer.Option(help="Action-field checkpoint (default: the shipped one).")] = None,
    untrained: Annotated[bool, typer.Option(help="Time an untrained network of the default configuration instead.")] = False,
    threads: Annotated[str, typer.Option(help="Comma-separated thread counts to time.")] = "1",
    repeats: Annotated[int, typer.Option(help="Timed decisions per case.", min=1)] = 30,
    backends: Annotated[str, typer.Option(help="Comma-separated runtimes to time side by side: torch, openvino.")] = "torch,openvino",
    sam_checkpoint: Annotated[Optional[Path], typer.Option(help="Spatial-action-map checkpoint (default: the shipped one, else untrained).")] = None,
) -> None:
    """Decision time (frame in, pull out) of each policy on each runtime, its network share, FLOPs and FLOP rate."""
    import torch

    from calibration.plane import TablePlane
    from mock_hardware.drivers import MockCamera
    from policies.action_field import DEFAULT_CHECKPOINT, ActionFieldPolicy
    from policies.base import tell_table
    from bench.policy import bench_decision, matmul_gflops, network_share_ms, time_ms
    from policies.checkpoint import load_checkpoint
    from policies.heuristic import HeuristicPolicy
    from policies.inference import resolve_backend
    from policies.network import ActionFieldNet
    from policies.spatial_action_map import (
        DEFAULT_SAM_CHECKPOINT,
        SpatialActionMapNet,
        SpatialActionMapPolicy,
        load_sam_checkpoint,
    )
    from robot_app.sim_setup import make_sim_cell
    from trials.segmentation import Background, segment

    cell = make_sim_cell("tshirt", None, "hard", 1_000_000)
    with MockCamera(cell) as camera:
        background = Background.from_frame(camera.capture_background())
        frame = camera.capture()
    mask = segment(frame, background).mask
    weights = None if untrained else (checkpoint or DEFAULT_CHECKPOINT)
    net = ActionFieldNet() if weights is None else load_checkpoint(weights, kind="action_field")[0]
    sam_weights = None if untrained else (sam_checkpoint or DEFAULT_SAM_CHECKPOINT)
    if sam_weights is not None and not Path(sam_weights).exists():
        sam_weights = None  # speed does not depend on the weights: time an untrained one
    runtimes = [resolve_backend(b.strip()) for b in backends.split(",") if b.strip()]
    typer.echo(f"640x480 frame, {net.config.width}x{net.config.height} network input, "
               f"{'untrained' if weights is None else 'trained'} action field; {repeats} decisions each")
    typer.echo("policy        backend   precision threads  decision ms  p10-p90 ms  network ms  GFLOP/dec  GFLOP/s  "
               "of fp32 / bf16 matmul peak")
    for n in (int(t) for t in threads.split(",")):
        torch.set_num_threads(n)
        peak32, peak16 = matmul_gflops(n), matmul_gflops(n, dtype=torch.bfloat16)
        results: dict[tuple[str, str], float] = {}
        for backend in runtimes:
            sam_net = SpatialActionMapNet() if sam_weights is None else None
            policies = (
                ("action_field", ActionFieldPolicy(net, n, True, backend, weights)),
                ("af_single", ActionFieldPolicy(net, n, False, backend, weights)),
                ("spatial_map", SpatialActionMapPolicy(sam_net, backend=backend) if sam_net is not None
                 else load_sam_checkpoint(sam_weights, backend)),
            )
            for name, policy in policies:
                tell_table(policy, cell.camera.T_world_camera(), TablePlane())  # the cell's table is z = 0
                slow = name == "spatial_map" and backend == "torch"  # seconds a decision: fewer repeats
                b = bench_decision(name, policy, frame, mask, max(3, repeats // 6) if slow else repeats,
                                   warmup=1 if slow else 3)
                network = network_share_ms(policy, frame, 3 if slow else repeats)
                results[(name, backend)] = b.median_ms
                rate = b.flops / (network / 1e3) / 1e9
                typer.echo(f"{name:<13} {backend:<9} {policy.runner.precision:<9} {n:>7}  {b.median_ms:11.1f}  "
                           f"{b.p10_ms:5.1f}-{b.p90_ms:<6.1f}{network:10.1f}  {b.flops / 1e9:9.2f}  {rate:7.0f}  "
                           f"{rate / peak32:5.2f} / {rate / peak16:4.2f}")
        h = bench_decision("heuristic", HeuristicPolicy(), frame, mask, repeats)
        typer.echo(f"{'heuristic':<13} {'-':<9} {'-':<9} {n:>7}  {h.median_ms:11.1f}  {h.p10_ms:5.1f}-{h.p90_ms:<6.1f}")
        # The mask every decision above starts from: frame in, pull out is this plus the decision.
        seg = time_ms(lambda: segment(frame, background), repeats)
        typer.echo(f"{'segmentation':<13} {'-':<9} {'-':<9} {n:>7}  {statistics.median(seg):11.1f}  "
                   f"{np.percentile(seg, 10):5.1f}-{np.percentile(seg, 90):<6.1f}")
        typer.echo(f"matmul peaks at {n} thread(s): fp32 {peak32:.0f} GFLOP/s, bf16 {peak16:.0f} GFLOP/s")
        for backend in runtimes:
            for name in ("action_field", "af_single"):
                typer.echo(f"spatial action map / {name} on {backend}: "
                           f"{results[('spatial_map', backend)] / results[(name, backend)]:.1f}x")
        if len(runtimes) > 1 and "torch" in runtimes:
            for name in ("action_field", "af_single", "spatial_map"):
                others = [b for b in runtimes if b != "torch"]
                for other in others:
                    typer.echo(f"{name}: torch / {other} {results[(name, 'torch')] / results[(name, other)]:.1f}x")


@bench_app.command("backends")
def bench_backends(
    store: Annotated[Path, typer.Option(help="Data store whose held-out images the decisions are compared on.")],
    images: Annotated[int, typer.Option(help="Held-out images to compare on.", min=1)] = 200,
    checkpoint: Annotated[Optional[Path], typer.Option(help="Action-field checkpoint (default: the shipped one).")] = None,
    int8: Annotated[bool, typer.Option(help="Also OpenVINO int8 (NNCF, calibrated on 200 training images of the store).")] = False,
    split: Annotated[str, typer.Option(help="val: the store's held-out scenes (for a model trained on it); all: every scene (for a model trained on other data).")] = "val",
) -> None:
    """Do the runtimes choose the same pulls as torch fp32? Pixel distance, angle, and true gain where labelled."""
    from policies.action_field import DEFAULT_CHECKPOINT, ActionFieldPolicy
    from bench.policy import decision_agreement
    from policies.store import PROPOSERS, DataStore
    from policies.training_data import held_out

    opened = DataStore.open(store)
    scenes, samples = opened.read_scenes(), opened.read_samples()
    if split not in ("val", "all"):
        raise typer.BadParameter("choose val or all", param_hint="--split")
    is_val = held_out(scenes["seed"], 0.1)
    val = (np.flatnonzero(is_val) if split == "val" else np.arange(len(is_val)))[:images]
    train_rows = np.flatnonzero(~is_val)[:200]
    # A labelled pull at a start pixel: the store's own action-field candidates are the torch policy's picks.
    labels = []
    for row in val:
        at = samples["scene"] == row
        labels.append({(round(float(x)), round(float(y))): float(g) for (x, y, _, _), g, who in
                       zip(samples["action"][at], samples["coverage_delta"][at], samples["proposer"][at])
                       if who == PROPOSERS.index("action_field")})
    weights = checkpoint or DEFAULT_CHECKPOINT
    torch_policy = ActionFieldPolicy.from_checkpoint(weights, threads=1, backend="torch")
    heights = None
    if torch_policy.reads_height:
        if not opened.has_heights:
            raise ConfigError(f"{weights} reads the cloth's height and {store} keeps none; give a store made with "
                              "`robot-app data expert --heights`")
        heights = scenes["height"]
    others = [("openvino", ActionFieldPolicy.from_checkpoint(weights, threads=1, backend="openvino", precision="f32")),
              ("openvino", ActionFieldPolicy.from_checkpoint(weights, threads=1, backend="openvino"))]
    if int8:
        from policies.inference import make_runner

        def calibration() -> list[np.ndarray]:  # training images of the store, never the compared ones
            return [q.network_input(scenes["rgb"][r], None if heights is None else heights[r])[0] for r in train_rows]

        q = ActionFieldPolicy.from_checkpoint(weights, threads=1, backend="torch")
        q.runner = make_runner(q.net, "openvino", weights, 1, "int8", calibration)
        others.append(("openvino", q))
    typer.echo(f"{len(val)} {'held-out ' if split == 'val' else ''}images of {store}; chosen pull against torch fp32 "
               "(mirror-averaged)")
    typer.echo("backend   precision  same pixel  median px  p90 px  median angle deg  labelled  gain torch  gain other")
    for name, policy in others:
        a = decision_agreement(torch_policy, policy, scenes["rgb"][val], scenes["mask"][val], labels,
                               None if heights is None else heights[val])
        typer.echo(f"{name:<9} {policy.runner.precision:<9} {a.same_pixel:10.1%}  {a.median_px:9.2f}  {a.p90_px:6.2f}  "
                   f"{a.median_angle_deg:16.2f}  {a.labelled:8d}  {a.gain_torch:+10.4f}  {a.gain_other:+10.4f}")
