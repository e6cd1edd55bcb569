"""The ``robot-app`` command line."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Optional

import numpy as np
import typer

from drivers.errors import ConfigError, RobotAppError, TrialInterrupted

app = typer.Typer(
    help="Garment smoothing with a single rubber tip (action-field method).",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)
sim_app = typer.Typer(help="The simulated cell (MuJoCo): look at scenes, try pulls.", no_args_is_help=True)
bench_app = typer.Typer(help="Benchmarks that print figures.", no_args_is_help=True)
app.add_typer(sim_app, name="sim")
data_app = typer.Typer(help="Training data from the simulated cell.", no_args_is_help=True)
app.add_typer(bench_app, name="bench")
app.add_typer(data_app, name="data")


def _add_calibrate() -> None:
    from robot_app.calibrate_cli import calibrate_app

    app.add_typer(calibrate_app, name="calibrate")


_add_calibrate()


def _add_eval() -> None:
    from robot_app.eval_cli import eval_cmd

    app.command("eval")(eval_cmd)


_add_eval()

GarmentOpt = Annotated[str, typer.Option(help="Catalogue category: tshirt, long_sleeve, pants, skirt, dress, jumpsuit, towel.")]
GarmentFileOpt = Annotated[
    Optional[Path], typer.Option(help='Your own outline: JSON {"name": ..., "polygon_m": [[x, y], ...]} in metres.')
]
def _difficulty(value: str) -> str:
    from mock_hardware.crumple import DIFFICULTIES

    if value not in DIFFICULTIES:
        raise typer.BadParameter(f"{value!r} is not a difficulty; choose one of {', '.join(DIFFICULTIES)}")
    return value


# The mesh of the simulated garment; the cell is tuned at 400 vertices, and memory and time grow fast beyond 2,000.
VERTEX_RANGE = (30, 2000)


def _vertices(value: int) -> int:
    lo, hi = VERTEX_RANGE
    if not lo <= value <= hi:
        raise typer.BadParameter(f"{value} vertices is outside [{lo}, {hi}]: fewer cannot make a garment's shape, more "
                                 "takes memory and minutes a pull (the cell is tuned at 400)")
    return value


DifficultyOpt = Annotated[str, typer.Option(help="Initial state: hard, easy or flat.", callback=_difficulty)]
SeedOpt = Annotated[int, typer.Option(help="Seed of the garment's size and its crumpled state.")]
VerticesOpt = Annotated[int, typer.Option(help="Target vertex count of the garment mesh (30 to 2,000).", callback=_vertices)]


def _cell(garment: str, garment_file: Path | None, difficulty: str, seed: int, vertices: int, random_appearance: bool):
    from robot_app.sim_setup import make_sim_cell

    return make_sim_cell(garment, garment_file, difficulty, seed, vertices, random_appearance)


@sim_app.command("show")
def sim_show(
    garment: GarmentOpt = "tshirt",
    garment_file: GarmentFileOpt = None,
    difficulty: DifficultyOpt = "hard",
    seed: SeedOpt = 0,
    vertices: VerticesOpt = 400,
    random_appearance: Annotated[bool, typer.Option(help="Draw colours, pattern and light from the seed.")] = False,
    out: Annotated[Path, typer.Option(help="PNG to write: RGB | depth | mask.")] = Path("scene.png"),
) -> None:
    """Render a (crumpled) garment on the simulated cell and print its coverage."""
    from mock_hardware.drivers import MockCamera
    from robot_app.views import frame_panel, save_rgb
    from trials.coverage import mask_coverage

    cell = _cell(garment, garment_file, difficulty, seed, vertices, random_appearance)
    with MockCamera(cell) as camera:
        frame = camera.capture()
        mask = camera.ground_truth_mask()
    state_cov = cell.coverage()
    image_cov = mask_coverage(mask, cell.flat_area_m2, frame.depth_m, frame.intrinsics)
    caption = f"{cell.outline.name} {difficulty} seed {seed}: coverage {state_cov:.3f}"
    save_rgb(out, frame_panel(frame, mask, caption))
    typer.echo(f"garment {cell.outline.name} ({len(cell.vertices)} vertices), {difficulty}, seed {seed}")
    typer.echo(f"coverage (simulator state) {state_cov:.3f}")
    typer.echo(f"coverage (image mask)      {image_cov:.3f}")
    typer.echo(f"wrote {out}")


@sim_app.command("pull")
def sim_pull_cmd(
    x: Annotated[float, typer.Option(help="Start pixel column.")],
    y: Annotated[float, typer.Option(help="Start pixel row.")],
    theta: Annotated[float, typer.Option(help="Direction in the image, degrees from +x towards +y.")],
    distance: Annotated[float, typer.Option(help="Pull length on the table, metres.")],
    garment: GarmentOpt = "tshirt",
    garment_file: GarmentFileOpt = None,
    difficulty: DifficultyOpt = "hard",
    seed: SeedOpt = 0,
    vertices: VerticesOpt = 400,
    press_force: Annotated[float, typer.Option(help="Press force, newtons.")] = 3.0,
    out: Annotated[Path, typer.Option(help="PNG to write: before | after.")] = Path("pull.png"),
) -> None:
    """Apply one pull on the simulated cell; save before/after and the coverage change."""
    from calibration.table_mapping import image_direction_to_table
    from drivers.types import PullCommand
    from mock_hardware.drivers import MockArm, MockCamera
    from robot_app.views import draw_pull, save_rgb

    cell = _cell(garment, garment_file, difficulty, seed, vertices, False)
    with MockCamera(cell) as camera, MockArm(cell) as arm:
        before = camera.capture()
        theta_rad = np.deg2rad(theta)
        start, direction, _ = image_direction_to_table(x, y, theta_rad, 1.0, before.intrinsics, camera.T_base_camera)
        cov0 = cell.coverage()
        result = arm.pull(PullCommand(start, direction, distance, press_force))
        after = camera.capture()
    cov1 = cell.coverage()
    distance_px = distance * before.intrinsics.fx / cell.camera.height_m
    save_rgb(out, np.concatenate([draw_pull(before.rgb, x, y, theta_rad, distance_px), after.rgb], axis=1))
    typer.echo(f"start ({start[0]:+.3f}, {start[1]:+.3f}) m, direction {theta:.1f} deg, {distance:.3f} m")
    typer.echo(
        f"contact {'yes' if result.contact_made else 'no'}, slid {result.distance_slid_m:.3f} m, "
        f"press force median {np.median(result.force_n) if result.force_n.size else 0:.2f} N, max {result.max_force_n:.2f} N"
    )
    if result.stop_reason:
        # Either why the pull stopped early or how it was changed (e.g. shortened).
        typer.echo(f"note: {result.stop_reason}")
    typer.echo(f"coverage {cov0:.3f} -> {cov1:.3f} ({cov1 - cov0:+.3f})")
    typer.echo(f"wrote {out}")


@bench_app.command("sim")
def bench_sim(
    samples: Annotated[int, typer.Option(help="Labelled samples per worker.")] = 10,
    garment: GarmentOpt = "long_sleeve",
    vertices: VerticesOpt = 400,
    workers: Annotated[int, typer.Option(help="Also time this many parallel workers (0: skip).")] = 2,
) -> None:
    """Time crumpling, pulls, renders and labelled samples on this machine."""
    from mock_hardware.benchmark import run_benchmark

    run_benchmark(samples=samples, garment=garment, vertices=vertices, workers=workers, echo=typer.echo)


@data_app.command("generate")
def data_generate(
    out: Annotated[Path, typer.Option(help="Zarr store to create or extend (resumes where it stopped).")],
    scenes: Annotated[int, typer.Option(help="Number of crumpled scenes (seeds start-seed ...).")] = 100,
    start_seed: Annotated[int, typer.Option(help="First scene seed (training seeds are < 1,000,000).")] = 0,
    categories: Annotated[str, typer.Option(help="Comma-separated garment categories, or 'all'.")] = "long_sleeve",
    pulls_per_scene: Annotated[int, typer.Option(help="Random pulls tried from each crumpled scene.")] = 12,
    hard_fraction: Annotated[float, typer.Option(help="Share of scenes crumpled hard (the rest easy).")] = 0.7,
    outward_fraction: Annotated[float, typer.Option(help="Share of pulls aimed within --outward-spread-deg of outward (centroid to start) instead of uniformly; 0 is the paper's uniform sampling.")] = 0.0,
    outward_spread_deg: Annotated[float, typer.Option(help="Half-width of the outward pulls' direction range, degrees.")] = 60.0,
    workers: Annotated[int, typer.Option(help="Worker processes on this machine.")] = 2,
    ray_address: Annotated[Optional[str], typer.Option(help="Run the scenes on a Ray cluster ('auto', 'ray://head:10001'), or 'local' for a Ray instance started here with --workers CPUs.")] = None,
    width: Annotated[int, typer.Option(help="Policy image width, px.")] = 128,
    height: Annotated[int, typer.Option(help="Policy image height, px.")] = 96,
    vertices: VerticesOpt = 400,
) -> None:
    """Generate labelled random pulls on crumpled garments (Zarr, appendable)."""
    from tqdm import tqdm

    from mock_hardware.garments import CATEGORIES
    from robot_app.datagen import GenerationConfig, generate

    cats = CATEGORIES if categories == "all" else tuple(c.strip() for c in categories.split(","))
    unknown = [c for c in cats if c not in CATEGORIES]
    if unknown:
        raise typer.BadParameter(f"unknown categories {unknown}; choose from {', '.join(CATEGORIES)} or 'all'")
    config = GenerationConfig(
        categories=cats, hard_fraction=hard_fraction, pulls_per_scene=pulls_per_scene,
        vertices=vertices, image_width=width, image_height=height,
        outward_fraction=outward_fraction, outward_spread_deg=outward_spread_deg,
    )
    bar = tqdm(total=scenes, unit="scene", dynamic_ncols=True)

    def progress(n: int, samples: int, elapsed: float) -> None:
        bar.update(n)
        bar.set_postfix(samples=samples, per_s=f"{samples / max(elapsed, 1e-9):.2f}")

    store = generate(out, range(start_seed, start_seed + scenes), config, workers=workers, progress=progress,
                     ray_address=ray_address)
    bar.close()
    typer.echo(f"{out}: {store.n_scenes} scenes, {store.n_samples} samples")


@data_app.command("expert")
def data_expert(
    out: Annotated[Path, typer.Option(help="Zarr store to create or extend (resumes where it stopped).")],
    seeds: Annotated[int, typer.Option(help="Number of crumpled scenes (seeds start-seed ...).")] = 100,
    start_seed: Annotated[int, typer.Option(help="First scene seed (training seeds are < 1,000,000).")] = 0,
    categories: Annotated[str, typer.Option(help="Comma-separated garment categories, or 'all'.")] = "long_sleeve",
    oracle_fraction: Annotated[float, typer.Option(help="Share of scenes rolled out by the oracle (every state labelled); the rest by the action field (last state labelled).")] = 0.3,
    candidates: Annotated[int, typer.Option(help="Pulls tried and labelled at each labelled state (K).")] = 12,
    hard_fraction: Annotated[float, typer.Option(help="Share of scenes crumpled hard (the rest easy).")] = 0.7,
    checkpoint: Annotated[Optional[Path], typer.Option(help="Action-field checkpoint that rolls out and proposes; default: the shipped one.")] = None,
    workers: Annotated[int, typer.Option(help="Worker processes on this machine.")] = 1,
    ray_address: Annotated[Optional[str], typer.Option(help="Run the scenes on a Ray cluster ('auto', 'ray://head:10001'), or 'local'.")] = None,
    vertices: VerticesOpt = 400,
) -> None:
    """On-policy expert data: pulls labelled at the states the oracle and the action field reach."""
    from tqdm import tqdm

    from mock_hardware.garments import CATEGORIES
    from robot_app.expert_data import ExpertDataConfig, generate_expert
    from robot_app.oracle import OracleConfig

    cats = CATEGORIES if categories == "all" else tuple(c.strip() for c in categories.split(","))
    per_source = max(candidates // 3, 1)  # a third from the network, a sixth from the heuristic, the rest uniform
    config = ExpertDataConfig(
        categories=cats, hard_fraction=hard_fraction, oracle_fraction=oracle_fraction, vertices=vertices,
        candidates=OracleConfig(candidates=candidates, from_action_field=per_source, from_heuristic=max(per_source // 2, 1)),
        checkpoint=str(checkpoint) if checkpoint else None,
    )
    bar = tqdm(total=seeds, unit="scene", dynamic_ncols=True)

    def progress(n: int, pulls: int, elapsed: float) -> None:
        bar.update(n)
        bar.set_postfix(pulls=pulls, per_s=f"{pulls / max(elapsed, 1e-9):.2f}")

    store = generate_expert(out, range(start_seed, start_seed + seeds), config, workers=workers, progress=progress,
                            ray_address=ray_address)
    bar.close()
    typer.echo(f"{out}: {store.n_scenes} labelled states, {store.n_samples} labelled pulls")


@data_app.command("summary")
def data_summary(
    store: Annotated[Path, typer.Argument(help="Zarr store written by `robot-app data generate`.")],
    first_scenes: Annotated[Optional[int], typer.Option(help="Only the store's first N scenes.")] = None,
) -> None:
    """Scenes, pulls and the distribution of their coverage gains, with the options the store was made with."""
    from policies.store import DataStore, label_summary

    opened = DataStore.open(store)
    s = label_summary(opened, first_scenes)
    typer.echo(f"{store}: {s['scenes']} scenes ({s['hard_scenes']} hard), {s['pulls']} labelled pulls")
    typer.echo(f"coverage gain: mean {s['mean']:+.4f}, sd {s['sd']:.4f}; {s['share_gain']:.0%} gain over 0.005, "
               f"{s['share_loss']:.0%} lose over 0.005")
    generation = dict(opened.attrs).get("generation", {})
    typer.echo("made with: " + ", ".join(f"{k}={v}" for k, v in generation.items()))


camera_app = typer.Typer(help="The RealSense camera.", no_args_is_help=True)
app.add_typer(camera_app, name="camera")


@camera_app.command("list")
def camera_list() -> None:
    """List connected RealSense devices with their serials."""
    from drivers.realsense import list_devices

    devices = list_devices()
    if not devices:
        typer.echo("no RealSense camera connected")
    for d in devices:
        typer.echo(f"{d['serial']}  {d['name']}  firmware {d['firmware']}  USB {d['usb']}")


@camera_app.command("record")
def camera_record(
    out: Annotated[Path, typer.Option(help="Recording to write (.db3).")],
    seconds: Annotated[float, typer.Option(help="How long to record.")] = 5.0,
    serial: Annotated[Optional[str], typer.Option(help="Device serial (default: the only one).")] = None,
    from_sim: Annotated[bool, typer.Option(help="Record the simulated cell's camera instead (no hardware).")] = False,
    garment: GarmentOpt = "tshirt",
    seed: SeedOpt = 0,
) -> None:
    """Record colour + depth to a file the driver can play back (--cell config or tests)."""
    if out.suffix != ".db3":
        raise RobotAppError(f"{out}: current librealsense records ROS 2 bags; use a .db3 file name")
    if from_sim:
        from mock_hardware.drivers import MockCamera
        from mock_hardware.realsense_recording import write_recording
        from robot_app.sim_setup import make_sim_cell

        cell = make_sim_cell(garment, None, "hard", seed)
        with MockCamera(cell) as camera:
            frames = [camera.capture() for _ in range(max(1, int(seconds * 30)))]
        write_recording(out, frames)
        typer.echo(f"wrote {len(frames)} simulated frames to {out}")
        return
    import time as _time

    from drivers.realsense import _rs

    rs = _rs()
    cfg = rs.config()
    if serial:
        cfg.enable_device(serial)
    cfg.enable_stream(rs.stream.color, 640, 480, rs.format.rgb8, 30)
    cfg.enable_stream(rs.stream.depth, 640, 480, rs.format.z16, 30)
    cfg.enable_record_to_file(str(out))
    pipeline = rs.pipeline()
    try:
        pipeline.start(cfg)
    except RuntimeError as exc:
        raise RobotAppError(f"could not start the camera ({exc}); `robot-app camera list` shows what is connected") from None
    t_end = _time.time() + seconds
    n = 0
    try:
        while _time.time() < t_end:
            pipeline.wait_for_frames(2000)
            n += 1
    finally:
        pipeline.stop()
    typer.echo(f"recorded {n} framesets to {out}")


@camera_app.command("background")
def camera_background(
    out: Annotated[Path, typer.Option(help="Where to save the empty-table model (.npz).")],
    serial: Annotated[Optional[str], typer.Option(help="Device serial (default: the only one).")] = None,
    frames: Annotated[int, typer.Option(help="Frames to average (depth holes are ignored).")] = 15,
) -> None:
    """Capture the empty table once, for garment segmentation on the real cell."""
    from drivers.realsense import RealSenseCamera, RealSenseConfig
    from trials.segmentation import Background

    with RealSenseCamera(RealSenseConfig(serial=serial)) as camera:
        shots = [camera.capture() for _ in range(max(1, frames))]
    rgb = np.median(np.stack([f.rgb for f in shots]), axis=0).astype(np.uint8)
    depths = np.stack([f.depth_m for f in shots])
    depths[depths == 0] = np.nan
    depth = np.nan_to_num(np.nanmedian(depths, axis=0), nan=0.0).astype(np.float32)
    Background(rgb, depth).save(out)
    typer.echo(f"saved the empty-table background of {camera.serial} to {out}")


@camera_app.command("flat-area")
def camera_flat_area(
    background: Annotated[Optional[Path], typer.Option(help="Empty-table model from `camera background` (real camera).")] = None,
    serial: Annotated[Optional[str], typer.Option(help="Device serial (default: the only one).")] = None,
    from_sim: Annotated[bool, typer.Option(help="Measure a flat garment on the simulated cell instead.")] = False,
    garment: GarmentOpt = "tshirt",
    seed: SeedOpt = 0,
) -> None:
    """Measure the flat garment's area (m^2) from one capture, for `run-trial --flat-area-m2`."""
    from trials.coverage import mask_area_m2
    from trials.segmentation import Background, segment

    if from_sim:
        from mock_hardware.drivers import MockCamera
        from robot_app.sim_setup import make_sim_cell

        cell = make_sim_cell(garment, None, "flat", seed)
        with MockCamera(cell) as camera:
            model = Background.from_frame(camera.capture_background())
            frame = camera.capture()
        truth = f" (the simulated garment's own: {cell.flat_area_m2:.4f} m^2)"
    else:
        from drivers.realsense import RealSenseCamera, RealSenseConfig

        if background is None:
            raise RobotAppError("pass --background (capture it once with `robot-app camera background`)")
        model = Background.load(background)
        with RealSenseCamera(RealSenseConfig(serial=serial)) as camera:
            frame = camera.capture()
        truth = ""
    seg = segment(frame, model)
    area = mask_area_m2(seg.mask, frame.depth_m, frame.intrinsics)
    if seg.touches_border:
        typer.echo("warning: the garment touches the image border; the area is too small")
    typer.echo(f"flat area {area:.4f} m^2{truth}")


@camera_app.command("reset")
def camera_reset(serial: Annotated[str, typer.Option(help="Serial of the one device to reset.")]) -> None:
    """Hardware-reset one RealSense (never every camera on the bus)."""
    from drivers.realsense import hardware_reset

    hardware_reset(serial)
    typer.echo(f"reset {serial}")


arm_app = typer.Typer(help="The UR arm.", no_args_is_help=True)
app.add_typer(arm_app, name="arm")


@arm_app.command("check")
def arm_check(
    ip: Annotated[str, typer.Option(help="Robot IP, or 'sim' for the RTDE stand-in on the simulated cell.")],
    model: Annotated[str, typer.Option(help="ur3e, ur5e, ur10e or ur16e.")] = "ur5e",
) -> None:
    """Connect, read pose, joints and forces, report; never moves the arm."""
    from drivers.ur_arm import URArm, URConfig

    if ip == "sim":
        from mock_hardware.cell import SimCell
        from mock_hardware.garments import catalogue_outline
        from mock_hardware.ur_standin import SimRTDE, standin_config, standin_interfaces

        arm = URArm(standin_config(), standin_interfaces(SimRTDE(SimCell(catalogue_outline("towel")))))
    else:
        arm = URArm(URConfig(ip=ip, model=model))
    with arm:
        T = arm.tcp_pose()
        q = arm.joint_positions()
        f = arm.tcp_force()
        state = arm.stop_state() or "normal"
    typer.echo(f"connected to {arm.identity}: safety {state}")
    typer.echo(f"TCP position (base) {T[0, 3]:+.4f} {T[1, 3]:+.4f} {T[2, 3]:+.4f} m")
    typer.echo("joints (deg) " + " ".join(f"{np.rad2deg(v):+8.2f}" for v in q))
    typer.echo(f"TCP force {f[0]:+.2f} {f[1]:+.2f} {f[2]:+.2f} N")
    fk = arm.kinematics.fk(q)
    typer.echo(f"FK of the joints vs the reported TCP: {np.linalg.norm(fk[:3, 3] - T[:3, 3]) * 1000:.2f} mm")


@bench_app.command("kinematics")
def bench_kinematics(
    model: Annotated[str, typer.Option(help="ur3e, ur5e, ur10e or ur16e.")] = "ur10e",
    pulls: Annotated[int, typer.Option(help="Random pulls to check.")] = 50,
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
    repeats: Annotated[int, typer.Option(help="Timed decisions per case.")] = 30,
    backends: Annotated[str, typer.Option(help="Comma-separated runtimes to time side by side: torch, openvino.")] = "torch,openvino",
    sam_checkpoint: Annotated[Optional[Path], typer.Option(help="Spatial-action-map checkpoint (default: the shipped one, else untrained).")] = None,
) -> None:
    """Decision time (frame in, pull out) of each policy on each runtime, its network share, FLOPs and FLOP rate."""
    import torch

    from mock_hardware.drivers import MockCamera
    from policies.action_field import DEFAULT_CHECKPOINT, ActionFieldPolicy
    from policies.benchmark import bench_decision, matmul_gflops, network_share_ms
    from policies.checkpoint import load_checkpoint
    from policies.heuristic import HeuristicPolicy
    from policies.inference import resolve_backend
    from policies.network import ActionFieldNet
    from policies.spatial_action_map import DEFAULT_SAM_CHECKPOINT, SpatialActionMapNet, SpatialActionMapPolicy, load_sam_checkpoint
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
    images: Annotated[int, typer.Option(help="Held-out images to compare on.")] = 200,
    checkpoint: Annotated[Optional[Path], typer.Option(help="Action-field checkpoint (default: the shipped one).")] = None,
    int8: Annotated[bool, typer.Option(help="Also OpenVINO int8 (NNCF, calibrated on 200 training images of the store).")] = False,
) -> None:
    """Do the runtimes choose the same pulls as torch fp32? Pixel distance, angle, and true gain where labelled."""
    from policies.action_field import DEFAULT_CHECKPOINT, ActionFieldPolicy
    from policies.benchmark import decision_agreement
    from policies.store import PROPOSERS, DataStore
    from policies.train import held_out

    opened = DataStore.open(store)
    scenes, samples = opened.read_scenes(), opened.read_samples()
    val = np.flatnonzero(held_out(scenes["seed"], 0.1))[:images]
    train_rows = np.flatnonzero(~held_out(scenes["seed"], 0.1))[:200]
    # A labelled pull at a start pixel: the store's own action-field candidates are the torch policy's picks.
    labels = []
    for row in val:
        at = samples["scene"] == row
        labels.append({(round(float(x)), round(float(y))): float(g) for (x, y, _, _), g, who in
                       zip(samples["action"][at], samples["coverage_delta"][at], samples["proposer"][at])
                       if who == PROPOSERS.index("action_field")})
    weights = checkpoint or DEFAULT_CHECKPOINT
    torch_policy = ActionFieldPolicy.from_checkpoint(weights, threads=1, backend="torch")
    others = [("openvino", ActionFieldPolicy.from_checkpoint(weights, threads=1, backend="openvino", precision="f32")),
              ("openvino", ActionFieldPolicy.from_checkpoint(weights, threads=1, backend="openvino"))]
    if int8:
        calibration = lambda: [scenes["rgb"][r].transpose(2, 0, 1) for r in train_rows]  # noqa: E731
        from policies.action_field import ActionFieldPolicy as AF
        from policies.checkpoint import load_checkpoint
        from policies.inference import make_runner

        q = AF(load_checkpoint(weights, kind="action_field")[0], threads=1, checkpoint=weights)
        q.runner = make_runner(q.net, "openvino", weights, 1, "int8", calibration)
        others.append(("openvino", q))
    typer.echo(f"{len(val)} held-out images of {store}; chosen pull against torch fp32 (mirror-averaged)")
    typer.echo("backend   precision  same pixel  median px  p90 px  median angle deg  labelled  gain torch  gain other")
    for name, policy in others:
        a = decision_agreement(torch_policy, policy, scenes["rgb"][val], scenes["mask"][val], labels)
        typer.echo(f"{name:<9} {policy.runner.precision:<9} {a.same_pixel:10.1%}  {a.median_px:9.2f}  {a.p90_px:6.2f}  "
                   f"{a.median_angle_deg:16.2f}  {a.labelled:8d}  {a.gain_torch:+10.4f}  {a.gain_other:+10.4f}")


@app.command("train")
def train_cmd(
    data: Annotated[list[Path], typer.Option(help="Zarr store written by `robot-app data generate`; repeat to train on several.")],
    out: Annotated[Path, typer.Option(help="Folder for checkpoints and loss curves.")] = Path("runs/train"),
    config: Annotated[Optional[Path], typer.Option(help="TOML config (default configs/train_default.toml).")] = None,
    epochs: Annotated[Optional[int], typer.Option(help="Override [train] epochs.")] = None,
    batch_size: Annotated[Optional[int], typer.Option(help="Override [train] batch_size.")] = None,
    lr: Annotated[Optional[float], typer.Option(help="Override [train] lr.")] = None,
    threads: Annotated[Optional[int], typer.Option(help="Override [train] threads (CPU).")] = None,
    label: Annotated[Optional[str], typer.Option(help="coverage_delta (smoothing) or iou_delta (alignment).")] = None,
    lambda_s: Annotated[Optional[float], typer.Option(help="Shape-loss weight (0 smoothing, 25 alignment).")] = None,
    model: Annotated[Optional[str], typer.Option(help="action_field (default) or spatial_action_map (the baseline).")] = None,
    rotations: Annotated[Optional[bool], typer.Option("--rotations/--no-rotations",
                                                      help="Override [train] rotations (random turns of the scene).")] = None,
    backbone_weights: Annotated[Optional[Path], typer.Option(help="A torchvision resnet18 state dict to start from.")] = None,
    init_from: Annotated[Optional[Path], typer.Option(
        help="Start from this checkpoint's weights (e.g. policies/checkpoints/action_field.pt) with a fresh "
             "optimizer and schedule: fine-tune on more or other data.")] = None,
    resume: Annotated[bool, typer.Option(help="Continue from OUT/last.pt if it exists.")] = True,
) -> None:
    """Train the action-field network, or the spatial-action-map baseline (CPU, or CUDA when present)."""
    from policies.train import train
    from policies.train_config import load_train_config

    cfg = load_train_config(config, {"epochs": epochs, "batch_size": batch_size, "lr": lr, "threads": threads,
                                     "label": label, "lambda_s": lambda_s, "model": model,
                                     "rotations": rotations})
    last = train(data, out, cfg, backbone_weights=backbone_weights, resume=resume, progress=typer.echo, init_from=init_from)
    typer.echo(f"checkpoint {last}; loss curves {out / 'loss_curves.png'}")


@app.command("export-checkpoint")
def export_checkpoint(
    source: Annotated[Path, typer.Option("--from", help="Training checkpoint (e.g. runs/train/last.pt).")],
    dest: Annotated[Path, typer.Option("--to", help="Where to write the shipping checkpoint.")] = Path("policies/checkpoints/action_field.pt"),
    eval_dir: Annotated[Optional[list[Path]], typer.Option("--eval", help="`robot-app eval` output folders to put in the model card.")] = None,
) -> None:
    """Write a training checkpoint as a shipping one (fp16 weights, no optimizer state) and its model card."""
    from policies.checkpoint import load_checkpoint, save_checkpoint
    from policies.model_card import copy_training_figures, write_model_card

    net, payload = load_checkpoint(source)
    extra = {k: v for k, v in payload["extra"].items()}
    extra["exported_from"] = str(source)
    save_checkpoint(dest, net, extra, half=True)
    try:
        figures = copy_training_figures(source.parent, dest.with_name(dest.stem + "_training"))
        card = write_model_card(dest.with_suffix(".md"), dest.name, {**payload, "extra": extra}, eval_dir, figures)
    except FileNotFoundError as exc:
        raise typer.BadParameter(str(exc), param_hint="--eval") from None
    typer.echo(f"wrote {dest} ({dest.stat().st_size / 1e6:.1f} MB, fp16, {payload.get('kind', 'action_field')}) and {card}")


@app.command("run-trial")
def run_trial(
    garment: GarmentOpt = "tshirt",
    garment_file: GarmentFileOpt = None,
    cell: Annotated[str, typer.Option(help="'sim' (MuJoCo, default), 'real' (./cell.toml), or a cell config TOML naming camera, arm, calibration and background.")] = "sim",
    policy: Annotated[str, typer.Option(help="auto (the shipped action field, else the heuristic), action_field (mirror-averaged), action_field_single, spatial_action_map, heuristic, random, or oracle (simulated cell only: best of 16 tried pulls).")] = "auto",
    checkpoint: Annotated[Optional[Path], typer.Option(help="Checkpoint of the learned policy.")] = None,
    arm: Annotated[str, typer.Option(help="Simulated cell: 'sim' (the cell's tip) or 'ur-sim' (the UR driver via the RTDE stand-in).")] = "sim",
    difficulty: DifficultyOpt = "hard",
    seed: SeedOpt = 0,
    vertices: VerticesOpt = 400,
    max_actions: Annotated[int, typer.Option(help="Stop after this many actions.", min=0, max=1000)] = 10,
    plateau_epsilon: Annotated[float, typer.Option(help="A gain at most this is no gain.")] = 0.01,
    plateau_actions: Annotated[int, typer.Option(help="Stop after this many actions without gain (0: never).", min=0)] = 3,
    repeat_radius_px: Annotated[float, typer.Option(help="Try a pull that gained under --plateau-epsilon again within this many pixels of its start only when nothing else is left (0: off).")] = 32.0,
    target_coverage: Annotated[float, typer.Option(help="Stop once coverage reaches this (>1: never).")] = 0.98,
    press_force: Annotated[Optional[float], typer.Option(help="Press force of each pull, newtons (default: the arm's configured press_force_n; at most its hard limit).")] = None,
    flat_area_m2: Annotated[Optional[float], typer.Option(help="The garment's flat area (default: the catalogue's, or measure it with `robot-app camera flat-area`).")] = None,
    out: Annotated[Optional[Path], typer.Option(help="Trial folder (default: runs/<time>_<garment>_seed<N>); an existing one is refused without --overwrite.")] = None,
    overwrite: Annotated[bool, typer.Option(help="Replace the record and recording of a trial already in --out.")] = False,
    dry_run: Annotated[bool, typer.Option(help="Plan and log every action without moving.")] = False,
    random_appearance: Annotated[bool, typer.Option(help="Simulated cell: colours and light from the seed.")] = False,
    backend: Annotated[str, typer.Option(help="Runtime of the learned policies: auto (OpenVINO when installed), openvino (bf16 on AMX, else f32), torch.")] = "auto",
    inject: Annotated[Optional[list[str]], typer.Option(help="With --arm ur-sim: a fault during the N-th pull, NAME@N; NAME is protective-stop, force-spike, disconnect or interrupt. Repeatable.")] = None,
    reobserve_after_force_limit: Annotated[bool, typer.Option(help="After a force-limit abort, observe again and go on instead of ending the trial.")] = False,
) -> None:
    """Run a smoothing trial: capture, segment, decide, pull, until plateau or max actions."""
    from robot_app.trial_setup import SimTrialSetup, default_trial_folder, make_policy, sim_trial_runner
    from robot_app.trial_safety import check_trial_folder, sigterm_raises
    from trials.runner import TrialConfig
    from trials.stopping import StopRule

    # Everything a user gave is checked here, before a cell is built or hardware connects.
    if flat_area_m2 is not None and not 0.01 <= flat_area_m2 <= 4.0:
        raise RobotAppError(f"--flat-area-m2 {flat_area_m2} is not a garment's area; give square metres, e.g. 0.25")
    if arm not in ("sim", "ur-sim"):
        raise typer.BadParameter(f"{arm!r} is not an arm of the simulated cell; choose sim or ur-sim", param_hint="--arm")
    if policy == "oracle" and cell != "sim":
        from robot_app.oracle import refuse_on_real_cell

        refuse_on_real_cell()
    real = None
    if cell != "sim":
        from robot_app.cell_config import RealCellConfig

        real = RealCellConfig.load(Path("cell.toml") if cell == "real" else Path(cell))
        real.check_files()  # calibration and background read and checked before anything connects
    press_force_n = resolve_press_force(press_force, arm, real)
    stop = StopRule(max_actions, plateau_epsilon, plateau_actions, target_coverage if target_coverage <= 1 else None)
    folder = out or default_trial_folder(Path("runs"), garment if garment_file is None else garment_file.stem, seed)
    check_trial_folder(folder, overwrite)
    config = TrialConfig(press_force_n, dry_run=dry_run, stop=stop, repeat_radius_px=repeat_radius_px,
                         repeat_min_gain=plateau_epsilon, reobserve_after_force_limit=reobserve_after_force_limit)
    if policy == "auto":
        from policies.action_field import DEFAULT_CHECKPOINT

        policy = "action_field" if checkpoint or DEFAULT_CHECKPOINT.exists() else "heuristic"
    chosen = make_policy(policy, seed, checkpoint, backend)
    if real is None:
        setup = SimTrialSetup(garment, garment_file, difficulty, seed, vertices, random_appearance, arm, flat_area_m2,
                              tuple(inject or ()))
        runner = sim_trial_runner(setup, chosen, folder, config, typer.echo)
        typer.echo(f"trial on the simulated cell: {garment_file or garment}, {difficulty}, seed {seed}, policy {policy}")
    else:
        from robot_app.cell_config import real_trial_runner
        from robot_app.sim_setup import garment_outline
        from mock_hardware.scene import SimCameraConfig

        if inject:
            raise ConfigError("--inject works on the simulated cell's UR stand-in only (--cell sim --arm ur-sim)")
        area = flat_area_m2 if flat_area_m2 is not None else garment_outline(garment, garment_file, None, SimCameraConfig()).area_m2
        runner = real_trial_runner(real, chosen, folder, config, area, typer.echo)
        typer.echo(f"trial on the real cell ({real.path}): flat area {area:.3f} m^2, policy {policy}")
    with sigterm_raises():
        result = runner.run()
    typer.echo(f"stopped: {result.stop_reason}")
    typer.echo(f"coverage {result.coverages[0]:.3f} -> {result.coverages[-1]:.3f} in {result.actions} actions")
    typer.echo(f"record and recording in {result.folder}")


def resolve_press_force(press_force: float | None, arm: str, real) -> float:
    """The press force a trial uses: the option, else the arm's configuration; checked against its hard limit."""
    from drivers.ur_arm import check_press_force

    if real is not None:
        arm_config = real.arm_config()
        configured, limit = arm_config.press_force_n, arm_config.hard_force_limit_n
    elif arm == "ur-sim":
        from mock_hardware.ur_standin import standin_config

        standin = standin_config()
        configured, limit = standin.press_force_n, standin.hard_force_limit_n
    else:
        from mock_hardware.pull import SimPullConfig

        configured, limit = SimPullConfig.press_force_n, SimPullConfig.hard_force_limit_n
    force = configured if press_force is None else press_force
    check_press_force(force, limit, "--press-force" if press_force is not None else "the configured press force")
    return float(force)


@app.command("replay")
def replay(
    trial: Annotated[Path, typer.Argument(help="A trial folder (or its trial.rrd).")],
    summary: Annotated[bool, typer.Option(help="Print the per-step table instead of opening the viewer.")] = False,
    web: Annotated[bool, typer.Option(help="Serve the web viewer (for headless machines).")] = False,
    repair: Annotated[bool, typer.Option(help="Only make a recording cut short by a kill whole again (no viewer).")] = False,
) -> None:
    """Open a logged trial in the Rerun viewer, or print its summary (a recording cut short by a kill is repaired first)."""
    import subprocess

    from trials.record import RECORDING_NAME, read_record

    folder = trial.parent if trial.suffix == ".rrd" else trial
    if summary:
        rec = read_record(folder)
        for number, why in rec.skipped:
            typer.echo(f"skipped line {number} of {folder / 'trial.jsonl'}: {why}", err=True)
        typer.echo(f"trial {rec.start.get('trial_id', '?')}  policy {rec.start.get('policy')}  "
                   f"garment {rec.start.get('garment', '?')}  cell {rec.start.get('cell', '?')}")
        typer.echo(f"{'step':>4}  {'coverage':>8}  {'gain':>7}  {'capture':>8}  {'segment':>8}  {'policy':>8}  {'execute':>9}")
        prev = None
        for s in rec.steps:
            t = {k: (v if isinstance(v, (int, float)) and not isinstance(v, bool) else float("nan"))
                 for k, v in s.get("timings_ms", {}).items()}
            gain = "" if prev is None else f"{s['coverage'] - prev:+.3f}"
            typer.echo(f"{s['step']:>4}  {s['coverage']:8.3f}  {gain:>7}  {t.get('capture', 0):8.1f}  "
                       f"{t.get('segment', 0):8.1f}  {t.get('policy', 0):8.1f}  {t.get('execute', 0):9.1f}")
            prev = s["coverage"]
        typer.echo(f"stopped: {rec.stop_reason}")
        return
    rrd = folder / RECORDING_NAME
    if not rrd.exists():
        raise RobotAppError(f"{rrd} does not exist; pass a folder written by `robot-app run-trial`")
    from trials.recording_repair import repair_recording, rerun_executable

    kept = repair_recording(rrd)
    if kept is not None:
        typer.echo(f"{rrd} had no footer (the trial was killed): rewrote it from the chunks it holds; "
                   f"the original is {kept}", err=True)
    if repair:
        typer.echo(f"{rrd} is complete" if kept is None else f"repaired {rrd}")
        return
    args = [rerun_executable(), str(rrd)] + (["--web-viewer", "--serve-web"] if web else [])
    raise typer.Exit(subprocess.call(args))


def main() -> None:
    try:
        app()
    except TrialInterrupted as exc:
        typer.echo(f"stopped by {exc}; the arm was sent to its safe state and the record closed", err=True)
        sys.exit(143)
    except RobotAppError as exc:
        typer.echo(f"error: {exc}", err=True)
        sys.exit(2)
    except KeyboardInterrupt:
        typer.echo("interrupted; the arm was sent to its safe state and the record closed", err=True)
        sys.exit(130)


if __name__ == "__main__":
    main()
