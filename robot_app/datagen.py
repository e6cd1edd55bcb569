"""Training data from the simulated cell: random pulls on crumpled garments.

Each scene is a seeded garment instance crumpled hard or easy; from its
snapshot, ``pulls_per_scene`` random pulls are tried (start on a visible
garment pixel, theta uniform, d uniform over the distance head's range),
each labelled with the change of coverage (the garment's projected area, and
what the camera sees of it) and of IoU with the target mask.
A scene's result depends only on its seed, so results do not depend on
how scenes are scheduled across workers.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from calibration.table_mapping import pixel_to_table
from drivers.errors import ConfigError
from mock_hardware.cell import SimCell, SimulationError
from mock_hardware.crumple import crumple
from mock_hardware.garments import CATEGORIES, catalogue_outline
from policies.store import recorded_physics_version
from mock_hardware.pull import sim_pull
from mock_hardware.render import CellRenderer
from mock_hardware.scene import Appearance, SimCameraConfig
from policies.geometry import PolicyImageSpec
from policies.splits import check_split
from policies.store import DIFFICULTY_CODES, DataStore, SceneRecord
from policies.targets import iou, random_fitting_pose, target_mask
from robot_app.seed_failures import SeedFailures, run_seed
from trials.coverage import flat_area_px, mask_coverage_px


@dataclass(frozen=True)
class GenerationConfig:
    categories: tuple[str, ...] = ("long_sleeve",)
    # Fraction of scenes crumpled hard (the rest easy).
    hard_fraction: float = 0.7
    pulls_per_scene: int = 12
    vertices: int = 400
    image_width: int = 128
    image_height: int = 96
    random_appearance: bool = True
    # Share of pulls whose direction is drawn within outward_spread_deg of "outward" (from
    # the garment's centroid through the start pixel) instead of uniformly. 0 is the paper's
    # uniform sampling. Why more: the policy pulls along its field, which points outward, and
    # the score learns from pulls near that direction; uniform sampling spends ~3/4 of the
    # simulator's time on pulls that teach it little (README, "Data").
    outward_fraction: float = 0.0
    outward_spread_deg: float = 60.0
    # Alignment data: a share of scenes laid flat (in a random pose, as every crumple ends), a share
    # of pulls aimed within outward_spread_deg of the target's centre (so some move the whole garment
    # towards it), and the mask after every pull (IoU labels for other targets, computed later).
    flat_fraction: float = 0.0
    target_fraction: float = 0.0
    after_masks: bool = False

    def __post_init__(self) -> None:
        for name in ("outward_fraction", "target_fraction", "hard_fraction", "flat_fraction"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"{name} {getattr(self, name)} is not a share; give 0 to 1")
        if self.hard_fraction + self.flat_fraction > 1.0:
            raise ConfigError(f"hard ({self.hard_fraction}) and flat ({self.flat_fraction}) scenes are more than all")
        if self.outward_fraction + self.target_fraction > 1.0:
            raise ConfigError("outward and target-aimed pulls are more than all pulls")
        if not 0.0 < self.outward_spread_deg <= 180.0:
            raise ConfigError(f"outward_spread_deg {self.outward_spread_deg} must lie in (0, 180]")


def scene_plan(seed: int, config: GenerationConfig) -> tuple[str, str]:
    """Category and difficulty of a scene, from its seed alone."""
    rng = np.random.default_rng([seed, 7])
    category = config.categories[int(rng.integers(len(config.categories)))]
    draw = rng.random()
    if draw < config.hard_fraction:
        return category, "hard"
    return category, "flat" if draw < config.hard_fraction + config.flat_fraction else "easy"


def pull_direction(rng: np.random.Generator, outward_px: np.ndarray, config: GenerationConfig,
                   to_target_px: np.ndarray | None = None) -> float:
    """A pull's image angle: uniform, or with probability ``outward_fraction`` near outward
    (``target_fraction``: near the direction to the target's centre)."""
    if config.outward_fraction == 0.0 and config.target_fraction == 0.0:
        return float(rng.uniform(-np.pi, np.pi))  # the paper's sampling, and the same draws as before the options
    draw = rng.random()
    aim = None
    if draw < config.outward_fraction:
        aim = outward_px
    elif draw < config.outward_fraction + config.target_fraction:
        aim = to_target_px
    if aim is not None and np.any(aim):
        spread = np.radians(config.outward_spread_deg)
        angle = np.arctan2(aim[1], aim[0]) + rng.uniform(-spread, spread)
        return float(np.angle(np.exp(1j * angle)))  # wrapped to (-pi, pi]
    return float(rng.uniform(-np.pi, np.pi))


def generate_scene(seed: int, config: GenerationConfig) -> SceneRecord | None:
    """Crumple one scene and label its random pulls (None if the physics diverged)."""
    spec = PolicyImageSpec(config.image_width, config.image_height)
    category, difficulty = scene_plan(seed, config)
    camera = SimCameraConfig()
    appearance = Appearance.random(seed) if config.random_appearance else Appearance()
    cell = SimCell(catalogue_outline(category, seed=seed), camera=camera, appearance=appearance, target_vertices=config.vertices)
    intr = spec.intrinsics(camera.intrinsics())
    T_base_camera = camera.T_world_camera()
    target = target_mask(cell.outline, intr, T_base_camera)
    rng = np.random.default_rng([seed, 11])
    try:
        with CellRenderer(cell) as renderer:
            crumple(cell, difficulty, seed)
            snap = cell.snapshot()
            rgb = spec.resize_rgb(renderer.rgb())
            full_mask = renderer.garment_mask()
            mask = spec.resize_mask(full_mask)
            if not mask.any():
                return None
            flat_px = flat_area_px(cell.flat_area_m2, camera.intrinsics(), camera.height_m)
            cov0, iou0 = cell.coverage(), iou(mask, target)
            view0 = mask_coverage_px(full_mask, flat_px)
            ys, xs = np.nonzero(mask)
            centroid = np.array([xs.mean(), ys.mean()])
            ty, tx = np.nonzero(target)
            target_centre = np.array([tx.mean(), ty.mean()])
            after_masks = []
            d_lo, d_hi = spec.d_range_px
            m_per_px = spec.metres_per_px(camera.intrinsics(), camera.height_m)
            rows: dict[str, list] = {k: [] for k in ("action", "coverage_delta", "view_coverage_delta", "iou_delta",
                                                     "slid_m", "contact")}
            for _ in range(config.pulls_per_scene):
                cell.restore(snap)
                pick = int(rng.integers(len(xs)))
                # Sub-pixel start inside the chosen pixel.
                x_px, y_px = xs[pick] + rng.uniform(-0.5, 0.5), ys[pick] + rng.uniform(-0.5, 0.5)
                start_px = np.array([x_px, y_px])
                theta = pull_direction(rng, start_px - centroid, config, target_centre - start_px)
                d_px = float(rng.uniform(d_lo, d_hi))
                start = pixel_to_table(x_px, y_px, intr, T_base_camera)
                # Image theta (y down) to table theta (y up): mirror the angle.
                try:
                    result = sim_pull(cell, start[:2], -theta, d_px * m_per_px)
                except SimulationError:
                    continue  # a local blow-up: this sample's label would be noise
                full_after = renderer.garment_mask()
                after_mask = spec.resize_mask(full_after)
                rows["action"].append((x_px, y_px, theta, d_px))
                rows["coverage_delta"].append(cell.coverage() - cov0)
                rows["view_coverage_delta"].append(mask_coverage_px(full_after, flat_px) - view0)
                rows["iou_delta"].append(iou(after_mask, target) - iou0)
                rows["slid_m"].append(result.distance_slid_m)
                rows["contact"].append(result.contact_made)
                if config.after_masks:
                    after_masks.append(after_mask)
    except SimulationError:
        return None
    return SceneRecord(
        rgb=rgb,
        mask=mask,
        seed=seed,
        category=CATEGORIES.index(category),
        difficulty=DIFFICULTY_CODES.index(difficulty),
        coverage=cov0,
        iou=iou0,
        samples={k: np.asarray(v) for k, v in rows.items()},
        target=target,
        after_masks=np.array(after_masks, bool).reshape(-1, *mask.shape) if config.after_masks else None,
    )


def scene_targets(seeds: np.ndarray, categories: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """The paper-pose target masks of scenes by their seeds (a seed fixes the garment's size), at ``shape``:
    for stores made before they kept them. Every generator builds its garment as ``catalogue_outline(category,
    seed=seed)`` under the default camera."""
    h, w = shape
    camera = SimCameraConfig()
    intr = PolicyImageSpec(w, h).intrinsics(camera.intrinsics())
    out = np.zeros((len(seeds), h, w), bool)
    for i, (seed, category) in enumerate(zip(seeds, categories)):
        out[i] = target_mask(catalogue_outline(CATEGORIES[int(category)], seed=int(seed)), intr, camera.T_world_camera())
    return out


# Seeds the random target poses of training (scene seed, variant, this) apart from the evaluation's.
TRAIN_TARGET_STREAM = 7331


def scene_target_bank(seeds: np.ndarray, categories: np.ndarray, shape: tuple[int, int], variants: int) -> np.ndarray:
    """(S, variants, H, W) target masks per scene: the paper's pose first, then random poses the garment fits
    in view at (``policies/targets.random_fitting_pose``), each drawn from the scene's seed."""
    h, w = shape
    camera = SimCameraConfig()
    intr = PolicyImageSpec(w, h).intrinsics(camera.intrinsics())
    T = camera.T_world_camera()
    out = np.zeros((len(seeds), variants, h, w), bool)
    for i, (seed, category) in enumerate(zip(seeds, categories)):
        outline = catalogue_outline(CATEGORIES[int(category)], seed=int(seed))
        out[i, 0] = target_mask(outline, intr, T)
        for v in range(1, variants):
            rng = np.random.default_rng([int(seed), v, TRAIN_TARGET_STREAM])
            out[i, v] = target_mask(outline, intr, T, random_fitting_pose(outline, intr, T, rng))
    return out


def _worker(args: tuple[int, GenerationConfig]) -> tuple[int, SceneRecord | None, str | None]:
    seed, config = args
    return run_seed(generate_scene, seed, config)


def _init_worker() -> None:
    # One thread per worker: the cell is single-threaded and extra BLAS or
    # OpenMP threads only fight over the cores.
    os.environ["OMP_NUM_THREADS"] = "1"


def store_attrs(config: GenerationConfig) -> dict:
    return cell_store_attrs({**asdict(config), "categories": list(config.categories)})


def cell_store_attrs(generation: dict) -> dict:
    """A store's attributes: how its samples were generated, and the physics and camera that made them."""
    import mujoco

    from mock_hardware.physics import DEFAULT_PHYSICS, PHYSICS_VERSION

    return {
        "generation": generation,
        "physics_version": PHYSICS_VERSION,
        "physics": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(DEFAULT_PHYSICS).items()},
        "camera": asdict(SimCameraConfig()),
        "versions": {"mujoco": mujoco.__version__, "robot_app": "0.1.0"},
        "categories": list(CATEGORIES),
        "difficulties": list(DIFFICULTY_CODES),
    }


# What a store's samples depend on; one store holds samples of one of each.
_GENERATION_SECTIONS = ("generation", "physics", "camera")
# Options added after stores were made: such a store was made with the default's behaviour.
_BEFORE_THE_KEY = {"generation": {"outward_fraction": 0.0, "outward_spread_deg": 60.0, "flat_fraction": 0.0,
                                  "target_fraction": 0.0, "after_masks": False, "rank_by": "projected",
                                  "task": "smooth", "heights": False,
                                  "candidates": {"nudges": 0}},
                   "physics": {"friction_cone": "pyramidal", "impratio": 1.0}}


def _differences(name: str, stored: dict, now: dict, before: dict) -> list[str]:
    """``name.key=old, not new`` for each setting of ``now`` that ``stored`` (or, for a key it lacks, what
    ``before`` says it was made with) does not match; nested settings key by key."""
    changed = []
    for key, value in now.items():
        default = before.get(key)
        old = stored.get(key, None if isinstance(default, dict) else default)
        if isinstance(value, dict) and isinstance(old, dict):
            changed += _differences(f"{name}.{key}", old, value, default if isinstance(default, dict) else {})
        elif old != value:
            changed.append(f"{name}.{key}={old!r}, not {value!r}")
    return changed


def check_same_generation(out: Path, stored: dict, attrs: dict) -> None:
    """Refuse to append to a store made with other generation options, physics or camera.

    Its attributes describe every sample in it; mixed samples would make them untrue.
    """
    old_physics, physics = recorded_physics_version(stored), attrs["physics_version"]
    if old_physics != physics:
        # Physics or meshes changed with the code: no option brings the old physics back.
        raise ConfigError(f"{out} was generated with another physics (physics_version={old_physics}, not "
                          f"{physics}); this code cannot add samples like its own: choose another --out "
                          "(or run the commit that made it)")
    changed = []
    for section in _GENERATION_SECTIONS:
        if section not in stored and section not in _BEFORE_THE_KEY:
            continue
        changed += _differences(section, stored.get(section, {}), attrs[section], _BEFORE_THE_KEY.get(section, {}))
    if not changed:
        return
    raise ConfigError(f"{out} was generated with {'; '.join(changed[:4])}; resume it with the same options "
                      "(they are in its zarr.json) or choose another --out")


def _ray_task(worker: Callable, init: Callable[[], None], args: tuple):
    init()
    return worker(args)


def ray_results(worker: Callable, init: Callable[[], None], todo: list[int], config, address: str,
                workers: int) -> Iterator:
    """Scenes on a Ray cluster (``address``, e.g. "auto" or "ray://head:10001"), or on a
    Ray instance started here for ``address == "local"``; results as they finish.

    Every node needs robot-app installed (``pip install -e .``) in the same
    environment; the store is written here only, by this process.
    """
    try:
        import ray
    except ImportError:
        raise ConfigError("--ray-address needs Ray: pip install 'ray>=2.40'") from None
    if address == "local":
        ray.init(num_cpus=max(workers, 1), include_dashboard=False, log_to_driver=False)
    else:
        try:
            ray.init(address=address, log_to_driver=False)
        except (ConnectionError, ValueError, RuntimeError) as exc:  # unreachable, or ray:// without ray[client]
            raise ConfigError(f"could not use the Ray cluster at {address!r} ({exc}); start one with `ray start --head`, "
                              "check the address, or install ray[client] for ray:// addresses") from None
    remote = ray.remote(num_cpus=1)(_ray_task)
    pending = [remote.remote(worker, init, (seed, config)) for seed in todo]
    try:
        while pending:
            finished, pending = ray.wait(pending, num_returns=1)
            yield ray.get(finished[0])
    finally:
        for ref in pending:
            ray.cancel(ref)
        ray.shutdown()


def generate(
    out: Path,
    seeds: Iterable[int],
    config: GenerationConfig,
    workers: int = 1,
    progress: Callable[[int, int, float], None] | None = None,
    ray_address: str | None = None,
) -> DataStore:
    """Generate scenes for ``seeds`` into ``out``, skipping those already there.

    Each scene depends only on its seed, so the store's content does not
    depend on how many workers (or which Ray nodes) made it.
    """
    seeds = list(seeds)
    check_split(seeds, "train")
    attrs = store_attrs(config)
    store = DataStore.create_or_open(out, config.image_height, config.image_width, attrs, config.after_masks)
    if config.after_masks and not store.has_after_masks:
        raise ConfigError(f"{out} keeps no masks after its pulls; --after-masks needs a new --out")
    check_same_generation(out, store.attrs, attrs)
    done = store.scene_seeds()
    todo = [s for s in seeds if s not in done]
    t0 = time.perf_counter()
    samples = 0
    if progress is not None:
        progress(len(seeds) - len(todo), 0, 0.0)  # the scenes already there

    def results() -> Iterator[tuple[int, SceneRecord | None, str | None]]:
        if ray_address:
            yield from ray_results(_worker, _init_worker, todo, config, ray_address, workers)
        elif workers <= 1:
            for seed in todo:
                yield _worker((seed, config))
        else:
            ctx = mp.get_context("spawn")
            with ctx.Pool(workers, initializer=_init_worker) as pool:
                yield from pool.imap_unordered(_worker, [(s, config) for s in todo])

    failures = SeedFailures(out)
    for seed, record, error in results():
        failures.note(seed, error)
        if record is not None:
            store.append_scene(record)
            samples += len(record.samples["action"])
        if progress is not None:
            progress(1, samples, time.perf_counter() - t0)
    failures.finish()
    return store
