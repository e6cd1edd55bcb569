"""On-policy expert data: labelled pulls at the states a trial reaches, not only fresh crumples.

A seed's scene is crumpled, then rolled out for a random 0-9 steps (drawn
from the seed) by one of two policies, and K candidate pulls are labelled
with their true coverage change at the states kept:

- ``oracle`` rollouts (``oracle_fraction`` of seeds): every step tries K
  pulls and executes the best, so every state on the way is labelled at no
  extra cost. These are the states a good policy passes through: partly and
  nearly smoothed garments, which fresh crumples never show.
- ``action_field`` rollouts (the rest): the current network takes the
  steps (with ``explore`` of its steps taken by one of its other top five
  pulls), and only the last state is labelled. These are the states the
  network itself reaches, with its own mistakes (the DAgger argument); its
  own top pulls are among the candidates, so the score learns where it
  over-rates them.

Candidates at a labelled state (``OracleConfig``): the action field's top
pulls, the heuristic's, and uniform random ones; each is stored with who
proposed it, its change of the coverage the camera sees (the label a trial
agrees with), of the garment's projected area and of its IoU with the
paper's target pose. A seed's states are committed together, and a seed's
result depends only on the seed, so the store does not depend on how seeds
were scheduled (one worker, several, or a Ray cluster) and a killed run
resumes.

For alignment (``task="align"``) the same, with the task's own policies: the
alignment model rolls out and proposes, the alignment heuristic proposes,
the oracle keeps the pull that gains the most IoU with the target, and a
rollout runs up to 35 steps (an alignment trial decides at steps 0-35).
``flat_fraction`` of its scenes start from the garment laid flat in a random
pose, as the alignment store's do.
"""

from __future__ import annotations

import hashlib
import multiprocessing as mp
import os
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from calibration.plane import height_map
from calibration.table_mapping import TableMapper
from drivers.errors import ConfigError, SafetyError
from drivers.types import PullAction
from mock_hardware.cell import SimulationError
from mock_hardware.drivers import MockCamera
from mock_hardware.garments import CATEGORIES
from policies.base import tell_table
from policies.geometry import PolicyImageSpec
from policies.splits import check_split
from policies.store import DIFFICULTY_CODES, ROLLOUTS, DataStore, SceneRecord
from policies.targets import iou, target_mask
from robot_app.oracle import (MaskObjective, OracleArm, OracleConfig, Outcome, Proposer, PullTrier,
                              camera_d_range_px, in_view_coverage, policy_pixel_px)
from robot_app.seed_failures import SeedFailures, run_seed

MAX_ROLLOUT_STEPS = {"smooth": 9, "align": 35}  # a trial decides at steps 0-9 (smoothing), 0-35 (alignment)
RANKINGS = ("in_view", "projected")


@dataclass(frozen=True)
class ExpertDataConfig:
    categories: tuple[str, ...] = ("long_sleeve",)  # the paper trains on long sleeves only
    hard_fraction: float = 0.7
    flat_fraction: float = 0.0  # share of scenes laid flat in a random pose (the rest easy crumples)
    oracle_fraction: float = 0.3
    explore: float = 0.25  # share of the network's rollout steps taken by another of its top five
    candidates: OracleConfig = field(default_factory=lambda: OracleConfig(candidates=12, from_action_field=4,
                                                                         from_heuristic=2))
    vertices: int = 400
    image_width: int = 128
    image_height: int = 96
    random_appearance: bool = True
    checkpoint: str | None = None  # the rollout network; None: the shipped one
    # What the oracle's rollouts keep the best pull by: "in_view", the coverage the camera sees (what a trial
    # scores), or "projected", the garment's projected area, which counts cloth slid out of view (stores made
    # before Dec 18). Every pull is labelled with both.
    rank_by: str = "in_view"
    task: str = "smooth"  # or "align": the alignment policies roll out and propose, the oracle keeps by IoU
    heights: bool = False  # keep each state's height map above the table (from the depth image) too

    def __post_init__(self) -> None:
        if self.rank_by not in RANKINGS:
            raise ConfigError(f"rank_by {self.rank_by!r} is not one of {', '.join(RANKINGS)}")
        if self.task not in MAX_ROLLOUT_STEPS:
            raise ConfigError(f"task {self.task!r} is not one of {', '.join(MAX_ROLLOUT_STEPS)}")
        if self.task == "align" and self.rank_by != "in_view":
            raise ConfigError("rank_by is for smoothing; alignment's oracle keeps the pull that gains the most IoU")
        for name in ("hard_fraction", "flat_fraction", "oracle_fraction", "explore"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"{name} {getattr(self, name)} is not a share; give 0 to 1")
        if self.hard_fraction + self.flat_fraction > 1.0:
            raise ConfigError(f"hard ({self.hard_fraction}) and flat ({self.flat_fraction}) scenes are more than all")
        unknown = [c for c in self.categories if c not in CATEGORIES]
        if unknown:
            raise ConfigError(f"unknown categories {unknown}; choose from {', '.join(CATEGORIES)}")


@dataclass(frozen=True)
class SeedPlan:
    category: str
    difficulty: str  # hard, easy or flat
    rollout: str  # "oracle" or "action_field"
    steps: int  # actions before the last labelled state


def seed_plan(seed: int, config: ExpertDataConfig) -> SeedPlan:
    """What a seed's scene is and how it is rolled out, from the seed alone."""
    rng = np.random.default_rng([seed, 7])
    category = config.categories[int(rng.integers(len(config.categories)))]
    draw = rng.random()
    difficulty = ("hard" if draw < config.hard_fraction
                  else "flat" if draw < config.hard_fraction + config.flat_fraction else "easy")
    rollout = "oracle" if rng.random() < config.oracle_fraction else "action_field"
    return SeedPlan(category, difficulty, rollout, int(rng.integers(0, MAX_ROLLOUT_STEPS[config.task] + 1)))


class _Policies:
    """The networks a worker loads once and keeps for every seed it runs."""

    cache: dict = {}

    @classmethod
    def get(cls, checkpoint: str | None, task: str = "smooth"):
        if (checkpoint, task) not in cls.cache:
            from policies.align_heuristic import AlignHeuristicPolicy
            from policies.heuristic import HeuristicPolicy
            from policies.registry import make_policy

            # The task's own pass: the smoothing field mirror-averaged as in trials, the alignment one as
            # its trials run it (policies/registry.py).
            field_policy = make_policy("action_field", checkpoint=_rollout_weights(checkpoint, task), task=task)
            heuristic = AlignHeuristicPolicy() if task == "align" else HeuristicPolicy()
            cls.cache[checkpoint, task] = (field_policy, heuristic)
        return cls.cache[checkpoint, task]


def _rollout_weights(checkpoint: str | None, task: str) -> Path:
    from policies.registry import task_checkpoint

    weights = Path(checkpoint) if checkpoint else task_checkpoint("action_field", task)
    if weights is None or not weights.exists():
        raise ConfigError(f"no action-field checkpoint for {task} at {weights}; give one with --checkpoint")
    return weights


def _to_policy_pixels(action: PullAction, scale: float) -> tuple[float, float, float, float]:
    """Camera-pixel pull to the store's policy-image pixels (the camera is ``scale`` times wider)."""
    return ((action.x_px + 0.5) / scale - 0.5, (action.y_px + 0.5) / scale - 0.5, action.theta_rad,
            action.distance_px / scale)


def generate_seed(seed: int, config: ExpertDataConfig) -> list[SceneRecord]:
    """One seed's labelled states (empty if the physics diverged beyond repair)."""
    from robot_app.sim_setup import make_sim_cell

    plan = seed_plan(seed, config)
    spec = PolicyImageSpec(config.image_width, config.image_height)
    field_policy, heuristic = _Policies.get(config.checkpoint, config.task)
    try:
        cell = make_sim_cell(plan.category, None, plan.difficulty, seed, config.vertices, config.random_appearance)
    except SimulationError:
        return []
    camera = MockCamera(cell)
    arm = OracleArm(cell)
    mapper = TableMapper(camera.intrinsics, camera.T_base_camera)
    tell_table(field_policy, mapper.T_base_camera, mapper.plane)
    view_coverage = in_view_coverage(cell, camera.ground_truth_mask)
    trier = PullTrier(cell, arm, mapper, config.candidates.press_force_n, view_coverage)
    proposer = Proposer(config.candidates, field_policy, heuristic, camera_d_range_px(cell, spec))
    proposer.reseed(seed)
    rng = np.random.default_rng([seed, 13])
    scale = policy_pixel_px(cell, spec)
    target = target_mask(cell.outline, spec.intrinsics(camera.intrinsics), camera.T_base_camera)
    if config.task == "align":
        # The paper's pose in camera pixels, as an alignment trial gives it: the proposers aim at it and the
        # oracle's tries are ranked by the true IoU with it.
        camera_target = target_mask(cell.outline, camera.intrinsics, camera.T_base_camera)
        proposer.set_target(camera_target)
        trier.objective = MaskObjective(camera.ground_truth_mask, lambda m: iou(m, camera_target))
    records: list[SceneRecord] = []
    try:
        for step in range(plan.steps + 1):
            frame = camera.capture()
            mask = camera.ground_truth_mask()
            if not mask.any():
                break
            decision = field_policy.act(frame, mask, k=max(5, config.candidates.from_action_field))
            outcomes: list[Outcome] = []
            if step == plan.steps or plan.rollout == "oracle":
                outcomes = trier.try_all(proposer.proposals(frame, mask, decision))
                # The in-view coverage change; for alignment the tries' gains are IoU, so it is measured on the
                # mask each try reached.
                if config.task == "smooth":
                    view_gains = [o.gain for o in outcomes]
                else:
                    view_before = view_coverage.measure(mask)
                    view_gains = [view_coverage.measure(o.after_mask) - view_before for o in outcomes]
                record = _record(seed, plan, step, frame.rgb, mask, outcomes, view_gains, cell, spec, target, scale)
                if config.heights:
                    record.height = spec.resize_height(height_map(frame.depth_m, frame.intrinsics,
                                                                  camera.T_base_camera, mapper.plane))
                records.append(record)
            if step == plan.steps:
                break
            if plan.rollout == "oracle":
                if not outcomes:
                    break
                # o.gain is the trier's objective: in-view coverage, or IoU for alignment
                best = max(outcomes, key=lambda o: o.gain if config.rank_by == "in_view" else o.coverage_delta)
                cell.restore(best.after)
            elif not _network_step(decision.candidates, rng, config.explore, arm, mapper, config):
                break
    except SimulationError:
        pass  # keep the states labelled before the blow-up: each stands on its own
    finally:
        camera.disconnect()
    return records


def _network_step(candidates: list[PullAction], rng: np.random.Generator, explore: float, arm: OracleArm,
                  mapper: TableMapper, config: ExpertDataConfig) -> bool:
    """Execute the network's pull (or, with probability ``explore``, another of its top five)."""
    order = list(range(len(candidates)))
    if len(order) > 1 and rng.random() < explore:
        first = int(rng.integers(1, min(5, len(order))))
        order.remove(first)
        order.insert(0, first)
    for i in order:
        try:
            arm.pull(mapper.to_command(candidates[i], config.candidates.press_force_n))
            return True
        except SafetyError:
            continue
    return False


def _record(seed: int, plan: SeedPlan, step: int, rgb: np.ndarray, mask: np.ndarray, outcomes: list[Outcome],
            view_gains: list[float], cell, spec: PolicyImageSpec, target: np.ndarray, scale: float) -> SceneRecord:
    small_mask = spec.resize_mask(mask)
    iou_now = iou(small_mask, target)
    # The alignment label, from the mask the trier's in-view objective drew after each pull.
    iou_delta = [iou(spec.resize_mask(o.after_mask), target) - iou_now for o in outcomes]
    return SceneRecord(
        rgb=spec.resize_rgb(rgb), mask=small_mask, seed=seed, category=CATEGORIES.index(plan.category),
        difficulty=DIFFICULTY_CODES.index(plan.difficulty), coverage=cell.coverage(), iou=iou_now,
        step=step, rollout=ROLLOUTS.index(plan.rollout) if step else ROLLOUTS.index("none"), target=target,
        samples={
            "action": np.array([_to_policy_pixels(o.action, scale) for o in outcomes], np.float32).reshape(-1, 4),
            "coverage_delta": np.array([o.coverage_delta for o in outcomes], np.float32),
            "view_coverage_delta": np.array(view_gains, np.float32),
            "iou_delta": np.array(iou_delta, np.float32),
            "slid_m": np.array([o.result.distance_slid_m for o in outcomes], np.float32),
            "contact": np.array([o.result.contact_made for o in outcomes], bool),
            "proposer": np.array([o.proposer for o in outcomes], np.int8),
        },
    )


def store_attrs(config: ExpertDataConfig) -> dict:
    from robot_app.datagen import cell_store_attrs

    generation = asdict(config)
    generation["categories"] = list(config.categories)
    generation["kind"] = "expert"
    # The rollouts depend on the network's weights, not on where its file lies.
    weights = _rollout_weights(config.checkpoint, config.task)
    generation["checkpoint_sha256"] = hashlib.sha256(weights.read_bytes()).hexdigest()[:16]
    generation.pop("checkpoint")
    return {**cell_store_attrs(generation), "rollouts": list(ROLLOUTS)}


def _worker(args: tuple[int, ExpertDataConfig]) -> tuple[int, list[SceneRecord] | None, str | None]:
    seed, config = args
    return run_seed(generate_seed, seed, config)


def _init_worker() -> None:
    # One thread per worker: the cell is single-threaded and extra BLAS or
    # OpenMP threads only fight over the cores.
    os.environ["OMP_NUM_THREADS"] = "1"
    import torch

    torch.set_num_threads(1)


def generate_expert(out: Path, seeds: Iterable[int], config: ExpertDataConfig, workers: int = 1,
                    progress: Callable[[int, int, float], None] | None = None,
                    ray_address: str | None = None) -> DataStore:
    """Generate ``seeds`` into ``out``, skipping those already there; progress(seeds done, pulls, seconds)."""
    from robot_app.datagen import check_same_generation, ray_results

    seeds = list(seeds)
    check_split(seeds, "train")
    attrs = store_attrs(config)
    store = DataStore.create_or_open(out, config.image_height, config.image_width, attrs, heights=config.heights)
    check_same_generation(out, store.attrs, attrs)
    done = store.scene_seeds() | set(store.attrs.get("empty_seeds", []))
    todo = [s for s in seeds if s not in done]
    t0 = time.perf_counter()
    pulls = 0
    if progress is not None:
        progress(len(seeds) - len(todo), 0, 0.0)

    def results() -> Iterator[tuple[int, list[SceneRecord] | None, str | None]]:
        if ray_address:
            yield from ray_results(_worker, _init_worker, todo, config, ray_address, workers)
        elif workers <= 1:
            _init_worker()
            for seed in todo:
                yield _worker((seed, config))
        else:
            with mp.get_context("spawn").Pool(workers, initializer=_init_worker) as pool:
                yield from pool.imap_unordered(_worker, [(s, config) for s in todo])

    failures = SeedFailures(out)
    for seed, records, error in results():
        failures.note(seed, error)
        if records:
            store.append_scenes(records)
            pulls += sum(len(r.samples["coverage_delta"]) for r in records)
        elif error is None:  # remembered so that a resumed run does not try it again (a failed seed is retried)
            store.group.attrs["empty_seeds"] = [*store.attrs.get("empty_seeds", []), seed]
        if progress is not None:
            progress(1, pulls, time.perf_counter() - t0)
    failures.finish()
    return store
