"""How much of a pull's coverage gain a policy could know: the same pull nudged slightly, from the same state.

    python bench/gain_noise.py --scenes 8 --out results/benchmarks/gain_noise.txt
    python bench/gain_noise.py --task align --after 15 --scenes 8 --out results/benchmarks/gain_noise_align_after15.txt

For each hard long sleeve (seeds from --first-seed, outside the training and evaluation ranges) it takes the
action field's top four and the heuristic's top two pulls of the fresh crumple, and runs each as given and
nudged --nudges times (start +-1 policy pixel, direction +-3 degrees, length +-3 %), every run from the same
restored snapshot. A policy sees the image, and an image cannot tell a pull from its nudge: the spread of gains
among the nudges of one pull is noise no policy can rank by; the spread between different pulls of one state is
what ranking can win. The oracle picks its best of 16 on both at once.

With ``--task align`` the state is the one the shipped alignment model's trial reaches after ``--after``
actions toward the paper's target pose, the pulls are its top four and the alignment heuristic's top two, and the
gain is the change of the true IoU with the target (the alignment oracle's objective).
"""

from __future__ import annotations

import argparse
import shutil
import statistics
from pathlib import Path

import numpy as np

from bench.report import print_and_keep
from bench.scene import FreshScene, fresh_crumple
from calibration.table_mapping import TableMapper
from mock_hardware.cell import SimulationError
from policies.action_field import ActionFieldPolicy
from policies.base import tell_table
from policies.heuristic import HeuristicPolicy
from robot_app.oracle import nudged, policy_pixel_px


def candidate_pulls(scene: FreshScene, field, heuristic) -> list:
    """The pulls tried at a state: the action field's top four and the heuristic's top two."""
    mapper = TableMapper(scene.camera.intrinsics, scene.camera.T_base_camera)
    tell_table(field, mapper.T_base_camera, mapper.plane)  # the shipped smoothing model reads the cloth's height
    return (field.act(scene.frame, scene.mask, k=4).candidates[:4]
            + heuristic.act(scene.frame, scene.mask, k=2).candidates[:2])


def nudged_outcomes(trier, pulls: list, rng: np.random.Generator, pixel_px: float, nudges: int, scale: float
                    ) -> list[list]:
    """Per pull, its outcome as given then its ``nudges`` nudged copies', all from the trier's state; a pull any of
    whose tries was refused is left out."""
    out = []
    for pull in pulls:
        tries = [pull] + [nudged(pull, rng, pixel_px, scale) for _ in range(nudges)]
        outcomes = trier.try_all([(a, 0) for a in tries])
        if len(outcomes) == len(tries):
            out.append(outcomes)
    return out


def scene_gains(seed: int, nudges: int, field: ActionFieldPolicy, heuristic: HeuristicPolicy, scale: float = 1.0
                ) -> list[list[float]] | None:
    """Per candidate pull: its gain as given, then its nudges' gains (None if the crumple diverged)."""
    try:
        with fresh_crumple(seed) as scene:
            outcomes = nudged_outcomes(scene.trier(), candidate_pulls(scene, field, heuristic),
                                       np.random.default_rng([seed, 5]), policy_pixel_px(scene.cell), nudges, scale)
            return [[o.coverage_delta for o in tries] for tries in outcomes]
    except SimulationError:
        return None


def align_state_gains(seed: int, after: int, nudges: int, scale: float, field, heuristic, folder: Path
                      ) -> list[list[float]] | None:
    """As ``scene_gains`` for alignment: IoU gains at the state the alignment model reaches after ``after`` actions."""
    from mock_hardware.drivers import MockCamera
    from policies.targets import iou
    from robot_app.oracle import MaskObjective
    from robot_app.sim_setup import make_sim_cell
    from robot_app.trial_setup import SimTrialSetup, runner_on_cell
    from trials.runner import TrialConfig
    from trials.stopping import StopRule

    try:
        cell = make_sim_cell("long_sleeve", None, "hard", seed)
        setup = SimTrialSetup(garment="long_sleeve", difficulty="hard", seed=seed, task="align")
        # No plateau stop and no target stop: the state is the one after exactly ``after`` actions.
        stop = StopRule.for_alignment(after, 0.01, after + 1, None)
        runner = runner_on_cell(cell, setup, field, folder / f"seed_{seed}", TrialConfig(stop=stop, rerun=False),
                                echo=lambda _: None)
        result = runner.run()
        target = runner.target_mask
        heuristic.set_target(target)
        camera = MockCamera(cell)
        camera.connect()
        try:
            scene = FreshScene(cell, camera, camera.capture(), camera.ground_truth_mask())
            trier = scene.trier(MaskObjective(camera.ground_truth_mask, lambda m: iou(m, target)))
            outcomes = nudged_outcomes(trier, candidate_pulls(scene, field, heuristic), np.random.default_rng([seed, 5]),
                                       policy_pixel_px(cell), nudges, scale)
            out = [[o.gain for o in tries] for tries in outcomes]
        finally:
            camera.disconnect()
        print(f"seed {seed}: IoU {result.ious[0]:.3f} -> {result.ious[-1]:.3f} after {result.actions} actions",
              flush=True)
        return out
    except SimulationError:
        return None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=8)
    parser.add_argument("--first-seed", type=int, default=3_000_000)
    parser.add_argument("--nudges", type=int, default=4)
    parser.add_argument("--scale", type=float, default=1.0, help="size of the nudges (1: 1 px, 3 deg, 3 %%)")
    parser.add_argument("--task", choices=["smooth", "align"], default="smooth")
    parser.add_argument("--after", type=int, default=15, help="align: the model's actions before the state tried")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    if args.task == "align" and args.after < 1:
        parser.error("--after must be 1 or more: the state tried is the one after that many of the model's actions")
    if args.task == "align":
        import tempfile

        import torch

        from policies.align_heuristic import AlignHeuristicPolicy
        from policies.registry import make_policy

        torch.set_num_threads(1)  # one core, as the smoothing path's policy
        field, heuristic = make_policy("action_field", task="align"), AlignHeuristicPolicy()
        trials = Path(tempfile.mkdtemp(prefix="gain_noise_align_"))
        what, state = "IoU gain", f"the alignment model's state after {args.after} actions"
    else:
        field, heuristic = ActionFieldPolicy.from_checkpoint(threads=1, backend="torch"), HeuristicPolicy()
        what, state = "coverage gain", "the fresh crumple"
    within, between, best_minus_mean, lines = [], [], [], []
    for seed in range(args.first_seed, args.first_seed + args.scenes):
        if args.task == "align":
            gains = align_state_gains(seed, args.after, args.nudges, args.scale, field, heuristic, trials)
        else:
            gains = scene_gains(seed, args.nudges, field, heuristic, args.scale)
        if not gains or len(gains) < 2:
            lines.append(f"seed {seed}: skipped (diverged or refused)")
            continue
        g = np.array(gains)  # (pulls, 1 + nudges)
        within.append(float(np.mean(g.std(axis=1, ddof=1))))
        between.append(float(g.mean(axis=1).std(ddof=1)))
        best_minus_mean.append(float(g.max() - g.mean()))
        lines.append(f"seed {seed}: gains as given {np.round(g[:, 0], 3).tolist()}; sd over nudges of each pull "
                     f"{np.round(g.std(axis=1, ddof=1), 3).tolist()}")
        print(lines[-1], flush=True)
    if args.task == "align":
        shutil.rmtree(trials, ignore_errors=True)  # the trials' records were only the way to the states
    summary = [
        f"{len(within)} hard long sleeves at {state}, {args.nudges} nudges per pull (start +-{args.scale:g} "
        f"policy px, +-{3 * args.scale:g} deg, +-{3 * args.scale:g} %), "
        f"6 pulls a state (action field top 4, heuristic top 2), {what}",
        f"sd of a pull's gain over its nudges (noise no image can rank): {statistics.mean(within):.4f}",
        f"sd of the mean gain between a state's pulls (what ranking can win): {statistics.mean(between):.4f}",
        f"best try of a state minus its mean (what a best-of-all-tries oracle gets): {statistics.mean(best_minus_mean):.4f}",
    ]
    task = f" --task align --after {args.after}" if args.task == "align" else ""
    print_and_keep(summary, args.out, f"python bench/gain_noise.py{task} --scenes {args.scenes} --first-seed "
                   f"{args.first_seed} --nudges {args.nudges} --scale {args.scale:g}", lines)


if __name__ == "__main__":
    main()
