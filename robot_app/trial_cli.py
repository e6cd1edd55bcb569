"""``robot-app run-trial`` and ``replay``."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Annotated, Optional

import typer

from drivers.errors import ConfigError, RobotAppError
from trials.stopping import StopRule
from robot_app.cli_options import (
    DifficultyOpt,
    GarmentFileOpt,
    GarmentOpt,
    SeedOpt,
    VerticesOpt,
    say_if_trained_for_another_task,
)


def any_target_policy(policy: str, checkpoint: Path | None) -> tuple[str, Path | None]:
    """The policy and weights that align to a pose or mask of the user's: a learned model must take its
    target as an input (the shipped ``_align_any`` one unless --checkpoint names one); auto falls back to
    the heuristic without one."""
    from policies.checkpoint import takes_target
    from policies.registry import learned, task_checkpoint

    shipped = task_checkpoint("action_field", "align", any_target=True)
    if policy == "auto":
        if checkpoint is None and not shipped.exists():
            return "heuristic", None
        policy = "action_field"
    if policy not in learned([policy]):
        return policy, checkpoint
    weights = checkpoint or task_checkpoint(policy, "align", any_target=True)
    if weights is None or not Path(weights).exists() or not takes_target(Path(weights)):
        raise ConfigError(f"{weights} is not an alignment model that takes its target (missing, or trained for the "
                          "paper's target pose only); align to a pose of your own with a target-conditioned "
                          "checkpoint (docs/alignment.md), --policy heuristic, or oracle on the simulated cell")
    return policy, Path(weights)


def run_trial(
    garment: GarmentOpt = "tshirt",
    garment_file: GarmentFileOpt = None,
    cell: Annotated[str, typer.Option(help="'sim' (MuJoCo, default), 'real' (./cell.toml), or a cell config TOML naming camera, arm, calibration and background.")] = "sim",
    policy: Annotated[str, typer.Option(help="auto (the shipped action field, else the heuristic), action_field (mirror-averaged), action_field_single, spatial_action_map, heuristic, random, oracle (simulated cell only: best of 16 tried pulls), or oracle_expected (the oracle's pulls ranked by 3 nudged copies each).")] = "auto",
    checkpoint: Annotated[Optional[Path], typer.Option(help="Checkpoint of the learned policy.")] = None,
    arm: Annotated[str, typer.Option(help="Simulated cell: 'sim' (the cell's tip) or 'ur-sim' (the UR driver via the RTDE stand-in).")] = "sim",
    difficulty: DifficultyOpt = "hard",
    seed: SeedOpt = 0,
    vertices: VerticesOpt = 400,
    task: Annotated[str, typer.Option(help="smooth (raise coverage) or align (pull the garment into a target pose; IoU).")] = "smooth",
    target_pose: Annotated[Optional[str], typer.Option(help="--task align: the target X,Y,YAW_DEG on the table (arm base frame, metres; the neck's direction, degrees from +x). Default: the paper's, centred under the camera, neck to the image's right.")] = None,
    target_mask: Annotated[Optional[Path], typer.Option(help="--task align: a target mask PNG of the camera's size (0 table, 255 garment) instead of a pose.")] = None,
    max_actions: Annotated[Optional[int], typer.Option(help="Stop after this many actions (default 10; 36 for --task align).", min=0, max=1000)] = None,
    plateau_epsilon: Annotated[float, typer.Option(help="A gain at most this is no gain.", min=0.0)] = 0.01,
    plateau_actions: Annotated[Optional[int], typer.Option(help="Stop after this many actions without gain (0: never; default 3, 10 for --task align).", min=0)] = None,
    repeat_radius_px: Annotated[float, typer.Option(help="Try a pull that gained under --plateau-epsilon again within this many pixels of its start only when nothing else is left (0: off).", min=0.0)] = 32.0,
    target_coverage: Annotated[float, typer.Option(help="Stop once coverage reaches this (>1: never).")] = StopRule.target_value,
    target_iou: Annotated[float, typer.Option(help="--task align: stop once IoU with the target reaches this (>1: never).")] = StopRule.for_alignment().target_value,
    press_force: Annotated[Optional[float], typer.Option(help="Press force of each pull, newtons (default: the arm's configured press_force_n; at most its hard limit).")] = None,
    flat_area_m2: Annotated[Optional[float], typer.Option(help="The garment's flat area (default: the catalogue's, or measure it with `robot-app camera flat-area`).")] = None,
    out: Annotated[Optional[Path], typer.Option(help="Trial folder (default: runs/<time>_<garment>_seed<N>); an existing one is refused without --overwrite.")] = None,
    overwrite: Annotated[bool, typer.Option(help="Replace the record and recording of a trial already in --out.")] = False,
    dry_run: Annotated[bool, typer.Option(help="Plan and log every action without moving.")] = False,
    random_appearance: Annotated[bool, typer.Option(help="Simulated cell: colours and light from the seed.")] = False,
    backend: Annotated[str, typer.Option(help="Runtime of the learned policies: auto (OpenVINO when installed), openvino (bf16 on AMX, else f32), torch.")] = "auto",
    inject: Annotated[Optional[list[str]], typer.Option(help="With --arm ur-sim: a fault during the N-th pull, NAME@N; NAME is protective-stop, force-spike, disconnect or interrupt. Repeatable.")] = None,
    reobserve_after_force_limit: Annotated[bool, typer.Option(help="After a force-limit abort, observe again and go on instead of ending the trial.")] = False,
    pull_length_scale: Annotated[float, typer.Option(help="Smoothing with the action field or the heuristic: their pull lengths times this (0.25-4).", min=0.25, max=4.0)] = 1.0,
    depth_noise_mm: Annotated[float, typer.Option(help="Simulated cell: the camera's RMS depth error at the table, mm, as a stereo camera's (a RealSense at 1.25 m: 3-6 mm unfiltered); 0: exact depth.", min=0.0, max=20.0)] = 0.0,
) -> None:
    """Run a smoothing (or alignment) trial: capture, segment, decide, pull, until plateau or max actions."""
    from robot_app.trial_safety import check_trial_folder, sigterm_raises
    from robot_app.trial_setup import (
        SimTrialSetup,
        default_trial_folder,
        make_policy,
        sim_trial_runner,
    )
    from policies.registry import check_task, policy_kind, task_checkpoint
    from policies.targets import TargetPose
    from trials.runner import TrialConfig

    # Everything a user gave is checked here, before a cell is built or hardware connects.
    check_task(task)
    pose = TargetPose.parse(target_pose) if target_pose is not None else None
    if task == "smooth" and (pose is not None or target_mask is not None):
        raise ConfigError("--target-pose and --target-mask are for alignment: add --task align")
    if flat_area_m2 is not None and not 0.01 <= flat_area_m2 <= 4.0:
        raise RobotAppError(f"--flat-area-m2 {flat_area_m2} is not a garment's area; give square metres, e.g. 0.25")
    if arm not in ("sim", "ur-sim"):
        raise typer.BadParameter(f"{arm!r} is not an arm of the simulated cell; choose sim or ur-sim", param_hint="--arm")
    if policy != "auto" and policy_kind(policy).simulated_only and cell != "sim":
        from robot_app.oracle import refuse_on_real_cell

        refuse_on_real_cell()
    real = None
    if cell != "sim":
        from robot_app.cell_config import RealCellConfig

        real = RealCellConfig.load(Path("cell.toml") if cell == "real" else Path(cell))
        real.check_files()  # calibration and background read and checked before anything connects
    press_force_n = resolve_press_force(press_force, arm, real)
    default = StopRule.for_task(task)
    target = target_iou if task == "align" else target_coverage
    stop = replace(default, max_actions=default.max_actions if max_actions is None else max_actions,
                   plateau_epsilon=plateau_epsilon,
                   plateau_actions=default.plateau_actions if plateau_actions is None else plateau_actions,
                   target_value=target if target <= 1 else None)
    folder = out or default_trial_folder(Path("runs"), garment if garment_file is None else garment_file.stem, seed)
    check_trial_folder(folder, overwrite)
    config = TrialConfig(press_force_n, dry_run=dry_run, stop=stop, repeat_radius_px=repeat_radius_px,
                         repeat_min_gain=plateau_epsilon, reobserve_after_force_limit=reobserve_after_force_limit)
    own_target = task == "align" and (pose is not None or target_mask is not None)
    if own_target:
        policy, checkpoint = any_target_policy(policy, checkpoint)
    elif policy == "auto":
        learned_ok = checkpoint or task_checkpoint("action_field", task).exists()
        policy = "action_field" if learned_ok else "heuristic"
    chosen = make_policy(policy, seed, checkpoint, backend, task, pull_length_scale)
    say_if_trained_for_another_task(checkpoint, task)
    if real is None:
        setup = SimTrialSetup(garment, garment_file, difficulty, seed, vertices, random_appearance, arm, flat_area_m2,
                              tuple(inject or ()), task, pose, target_mask, depth_noise_mm)
        runner = sim_trial_runner(setup, chosen, folder, config, typer.echo)
        typer.echo(f"trial on the simulated cell: {garment_file or garment}, {difficulty}, seed {seed}, policy {policy}")
    else:
        from mock_hardware.scene import SimCameraConfig
        from robot_app.cell_config import real_trial_runner
        from robot_app.sim_setup import garment_outline

        if inject:
            raise ConfigError("--inject works on the simulated cell's UR stand-in only (--cell sim --arm ur-sim)")
        if depth_noise_mm:
            raise ConfigError("--depth-noise-mm is the simulated camera's; a real camera brings its own")
        outline = garment_outline(garment, garment_file, None, SimCameraConfig())
        area = flat_area_m2 if flat_area_m2 is not None else outline.area_m2
        target = None
        if task == "align":
            from robot_app.trial_setup import SimTrialSetup, alignment_target

            align = SimTrialSetup(garment, garment_file, task=task, target_pose=pose, target_mask_file=target_mask)
            target = lambda intrinsics, T_base_camera, height_m, table_z_m: alignment_target(  # noqa: E731
                align, outline, intrinsics, T_base_camera, area, height_m, table_z_m)
        runner = real_trial_runner(real, chosen, folder, config, area, typer.echo, target)
        typer.echo(f"trial on the real cell ({real.path}): flat area {area:.3f} m^2, policy {policy}")
    try:
        with sigterm_raises():
            result = runner.run()
    except KeyboardInterrupt:
        typer.echo(f"interrupted (Ctrl-C): the arm was sent to its safe state; the record is in {folder}", err=True)
        raise typer.Exit(130) from None
    typer.echo(f"stopped: {result.stop_reason}")
    typer.echo(f"coverage {result.coverages[0]:.3f} -> {result.coverages[-1]:.3f} in {result.actions} actions")
    if result.ious:
        typer.echo(f"IoU with the target {result.ious[0]:.3f} -> {result.ious[-1]:.3f}")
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
        aligned = any("iou" in s for s in rec.steps)
        if aligned:
            typer.echo(f"task align, target {rec.start.get('target', '?')}")
        iou_head = f"  {'IoU':>6}  {'gain':>7}" if aligned else ""
        typer.echo(f"{'step':>4}  {'coverage':>8}  {'gain':>7}{iou_head}  {'capture':>8}  {'segment':>8}  "
                   f"{'policy':>8}  {'execute':>9}")
        prev, prev_iou = None, None
        for s in rec.steps:
            t = {k: (v if isinstance(v, (int, float)) and not isinstance(v, bool) else float("nan"))
                 for k, v in s.get("timings_ms", {}).items()}
            gain = "" if prev is None else f"{s['coverage'] - prev:+.3f}"
            iou_cols = ""
            if aligned:
                now = s.get("iou", float("nan"))
                iou_gain = "" if prev_iou is None else f"{now - prev_iou:+.3f}"
                iou_cols = f"  {now:6.3f}  {iou_gain:>7}"
                prev_iou = now
            typer.echo(f"{s['step']:>4}  {s['coverage']:8.3f}  {gain:>7}{iou_cols}  {t.get('capture', 0):8.1f}  "
                       f"{t.get('segment', 0):8.1f}  {t.get('policy', 0):8.1f}  {t.get('execute', 0):9.1f}")
            prev = s["coverage"]
        if rec.end is None:  # the end line is written last, whatever ends the trial
            typer.echo("no end line yet: the trial is still running, or its process was killed before it ended")
        else:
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
