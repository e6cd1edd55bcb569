"""Training the action-field network on the simulated data.

Data: a Zarr store from ``robot-app data generate``, pruned as the paper
does (negative labels dropped, low-value ones down-sampled). Validation
holds out whole scenes. Augmentation (``policies/augment.py``): mirrors
and turns of the whole scene that move the pull with it, and colour jitter
(labels unchanged).
"""

from __future__ import annotations

import csv
import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from drivers.errors import ConfigError
from policies.augment import augment, mirror_top_bottom
from policies.checkpoint import load_checkpoint, save_checkpoint
from policies.losses import LossWeights, action_field_loss
from policies.map_figure import edge_outwardness, predict_maps, write_map_figure
from policies.network import ActionFieldNet, NetworkConfig, load_backbone_weights, with_target_input
from policies.spatial_action_map import SpatialActionMapNet, StackConfig, spatial_action_map_loss
from policies.registry import network_class, network_spec
from policies.store import DataStore


# Sample fields a model can be trained to score: smoothing by projected area or by what the camera sees of the
# garment (stores made before Dec 18 lack the second), alignment by the IoU with the target.
LABELS = ("coverage_delta", "view_coverage_delta", "iou_delta")


@dataclass(frozen=True)
class PruneConfig:
    drop_negative: bool = True
    low_threshold: float = 0.005  # coverage change below this is "low value"
    keep_low_fraction: float = 0.3
    seed: int = 0


@dataclass(frozen=True)
class TrainConfig:
    epochs: int = 30
    batch_size: int = 32
    lr: float = 1e-3
    # "cosine": lr * (1 + cos(pi * epoch / epochs)) / 2 each epoch, so a fixed
    # CPU budget ends on small steps; "constant" keeps lr.
    lr_schedule: str = "cosine"
    weight_decay: float = 1e-4
    val_fraction: float = 0.1
    label: str = "coverage_delta"  # one of LABELS
    # "action_field", or "spatial_action_map" for the baseline (same data, same backbone).
    model: str = "action_field"
    # Coverage changes are a few hundredths; scaled so that SmoothL1 works
    # in its quadratic range and the scores sit on the scale of gt_b = -1.
    score_scale: float = 10.0
    # Random turns of the scene about the garment (with the pull); mirrors are always on.
    rotations: bool = True
    # One forward pass per image for all of its labelled pulls (the action
    # field scores every pixel, so each pull supervises only its own disk):
    # an epoch then costs one pass per scene, not per sample. batch_size
    # counts images then. The spatial-action-map baseline always goes per sample.
    group_by_scene: bool = True
    threads: int = 2
    seed: int = 0
    loss: LossWeights = field(default_factory=LossWeights)
    prune: PruneConfig = field(default_factory=PruneConfig)
    # NetworkConfig keys other than width and height (those come from the
    # data), e.g. {"decoder_channels": [128, 64, 32, 16, 16]}; empty: the defaults.
    network: dict = field(default_factory=dict)
    # Train on the store's first share of scene seeds (in the order they were generated): a learning curve.
    data_fraction: float = 1.0
    # Only the first max_seeds scene seeds the stores hold (0: all), before data_fraction: the points of
    # a learning curve then stay the same while a generator keeps adding to the store.
    max_seeds: int = 0
    # Alignment to any target: the target mask is an input channel, and each scene is trained towards
    # target_variants targets (the paper's pose and random ones it fits at), labelled from the masks the
    # store kept after each pull; scenes without them train towards the paper's pose only.
    conditioned: bool = False
    target_variants: int = 8
    # "state": each label minus the mean label of its state's pulls (all of them, before pruning), so that the
    # model learns which of a state's pulls is better, not how easy the state is (a third of the expert store's
    # label variance lies between states); a policy's arg-max needs only the order within a state. "none": the
    # gain itself.
    label_baseline: str = "none"

    def __post_init__(self) -> None:
        if self.label_baseline not in ("none", "state"):
            raise ConfigError(f"label_baseline {self.label_baseline!r} is not none or state")
        if not 0.0 < self.data_fraction <= 1.0:
            raise ConfigError(f"data_fraction {self.data_fraction} must lie in (0, 1]")
        if self.max_seeds < 0:
            raise ConfigError(f"max_seeds {self.max_seeds} must be 0 (all) or a count of scene seeds")
        if self.label not in LABELS:
            raise ConfigError(f"unknown label {self.label!r}; use view_coverage_delta or coverage_delta (smoothing: "
                              "the coverage the camera sees, or the projected area), or iou_delta (alignment)")
        if self.conditioned and (self.label != "iou_delta" or self.model != "action_field"):
            raise ConfigError("a target-conditioned model is an action field trained for alignment (label iou_delta)")
        if self.target_variants < 1:
            raise ConfigError(f"target_variants {self.target_variants} must be at least 1 (the paper's pose)")

    @property
    def alignment(self) -> bool:
        """Trained for one target pose: only the top-bottom mirror keeps a pull's IoU label (the target,
        neck to the image's right, is its own mirror image top to bottom); turns and left-right mirrors do not.
        A target-conditioned model sees its target, which turns and mirrors with the scene."""
        return self.label == "iou_delta" and not self.conditioned


def prune_indices(labels: np.ndarray, config: PruneConfig) -> np.ndarray:
    """Indices kept: negatives dropped, low-value samples down-sampled."""
    rng = np.random.default_rng(config.seed)
    keep = np.ones(len(labels), bool)
    if config.drop_negative:
        keep &= labels >= 0
    low = keep & (labels < config.low_threshold)
    keep[low] = rng.random(int(low.sum())) < config.keep_low_fraction
    return np.flatnonzero(keep)


def held_out(seeds: np.ndarray, fraction: float, split_seed: int = 0) -> np.ndarray:
    """Which scenes (by their seeds) are validation scenes.

    Each scene's lot is drawn from its own seed, so a store that grows keeps
    its held-out scenes held out: a resumed or fine-tuned run never
    validates on scenes it trained on. At least one scene is held out and
    one trained on when there are two or more.
    """
    draws = np.array([np.random.default_rng([int(s), split_seed, 97]).random() for s in seeds])
    out = draws < fraction
    if len(seeds) > 1 and fraction > 0:
        if not out.any():
            out[np.argmin(draws)] = True
        if out.all():
            out[np.argmax(draws)] = False
    return out


def first_seeds(scene_seed: np.ndarray, samples: dict[str, np.ndarray], fraction: float,
                max_seeds: int = 0) -> dict[str, np.ndarray]:
    """The samples of the first ``fraction`` of the scene seeds (of the first ``max_seeds`` when not 0),
    in the order the store holds them."""
    order = list(dict.fromkeys(scene_seed.tolist()))
    if max_seeds:
        if max_seeds > len(order):
            raise ConfigError(f"max_seeds {max_seeds}: the stores hold only {len(order)} scene seeds; "
                              "give at most that, or 0 for all")
        order = order[:max_seeds]
    keep = set(order[: max(1, math.ceil(fraction * len(order)))])
    rows = np.array([int(scene_seed[s]) in keep for s in samples["scene"]], bool)
    return {k: v[rows] for k, v in samples.items()}


def colour_jitter(rgb: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(N, H, W, 3) images with a random per-channel and overall gain each (labels unchanged)."""
    n = len(rgb)
    gains = rng.uniform(0.8, 1.2, size=(n, 1, 1, 3)) * rng.uniform(0.85, 1.15, size=(n, 1, 1, 1))
    return np.clip(rgb.astype(np.float32) * gains, 0, 255)


# Target masks of a store's scenes that were made before stores kept them: (seeds, categories, (H, W)) -> (S, H, W).
TargetProvider = Callable[[np.ndarray, np.ndarray, tuple[int, int]], np.ndarray]
# Targets of a target-conditioned model's training: (seeds, categories, (H, W), variants) -> (S, variants, H, W),
# the paper's pose first.
TargetBank = Callable[[np.ndarray, np.ndarray, tuple[int, int], int], np.ndarray]
# A turn that changes a target's area by more than this (it left the view, or the border was smeared in) is not used.
MAX_TARGET_CHANGE = 0.02


def read_stores(stores: Sequence[DataStore], target_provider: TargetProvider | None = None
                ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """The scenes and samples of several stores as one (each sample's scene index shifted).

    Target masks: a store without them gets them from ``target_provider``; without one, a mix of stores
    with and without targets reads as having none.
    """
    shapes = {store.image_shape for store in stores}
    if len(shapes) > 1:
        raise ConfigError(f"the stores hold images of different sizes {sorted(shapes)}; train on stores of one resolution")
    versions = sorted({store.physics_version for store in stores})
    if len(versions) > 1:
        raise ConfigError(f"the stores were made with different physics (versions {versions}): their scenes do not "
                          "share one physics; train on stores of one version (`physics_version` in each store's "
                          "zarr.json, `cell.version` in older stores)")
    parts = [(store.read_scenes(), store.read_samples()) for store in stores]
    for store, (scenes, _) in zip(stores, parts):
        if "target" not in scenes and target_provider is not None:
            scenes["target"] = target_provider(scenes["seed"], scenes["category"], store.image_shape)
    if not all("target" in scenes for scenes, _ in parts):
        for scenes, _ in parts:
            scenes.pop("target", None)
    # One store may hold several states of one seed (a rollout); two stores must not share a seed.
    seeds = np.concatenate([np.unique(scenes["seed"]) for scenes, _ in parts])
    if len(np.unique(seeds)) < len(seeds):
        raise ConfigError("the stores share scene seeds: the same scene would be trained on twice; "
                          "generate the other store from other seeds (--start-seed)")
    offsets = np.cumsum([0] + [len(scenes["seed"]) for scenes, _ in parts[:-1]])
    scenes = {k: np.concatenate([sc[k] for sc, _ in parts]) for k in parts[0][0]}
    samples = {k: np.concatenate([sm[k] + (off if k == "scene" else 0) for (_, sm), off in zip(parts, offsets)])
               for k in parts[0][1]}
    return scenes, samples


class TrainingData:
    """Everything in memory: the stores' images are small (128x96).

    A row is one labelled pull towards one target: ``scene`` (the state's image), ``variant`` (which of the
    scene's targets; always 0, the store's own, unless the model is target-conditioned), ``action``, ``label``.
    """

    def __init__(self, store: DataStore | Sequence[DataStore], config: TrainConfig,
                 target_provider: TargetProvider | None = None, target_bank: TargetBank | None = None) -> None:
        stores = [store] if isinstance(store, DataStore) else list(store)
        if config.loss.lambda_s > 0 and target_provider is None and not all(s.has_targets for s in stores):
            raise ConfigError("the shape loss (lambda_s > 0) needs each scene's target mask; these stores were made "
                              "before they kept one: train with `robot-app train` (it draws them from the scenes' "
                              "seeds) or generate alignment data (docs/alignment.md)")
        if config.conditioned and target_bank is None:
            raise ConfigError("a target-conditioned model needs its training targets drawn from the scenes' seeds: "
                              "train it with `robot-app train --conditioned`")
        scenes, samples = read_stores(stores, target_provider if config.loss.lambda_s > 0 else None)
        self.rgb = scenes["rgb"]
        self.mask = scenes["mask"]
        self.target = scenes.get("target")  # (S, H, W) bool, or None
        self.scene_seed = scenes["seed"]
        self.conditioned = config.conditioned
        # (S, V, H, W): the targets a conditioned model trains towards, the paper's pose first.
        self.bank = (target_bank(scenes["seed"], scenes["category"], stores[0].image_shape, config.target_variants)
                     if config.conditioned else None)
        after = _after_masks(stores) if config.conditioned else None
        if config.data_fraction < 1.0 or config.max_seeds:
            if after is not None:
                samples["after_row"] = np.arange(len(samples["scene"]))
            samples = first_seeds(scenes["seed"], samples, config.data_fraction, config.max_seeds)
            if after is not None:
                after = after[samples.pop("after_row")]
        labels = samples[config.label].astype(np.float32)
        if np.isnan(labels).any():
            unlabelled = [str(s.path) for s in stores if np.isnan(s.read_samples()[config.label]).any()]
            raise ConfigError(f"{', '.join(unlabelled)} has no {config.label} label (made before the generator "
                              "recorded it): train with label = \"coverage_delta\" or on a store generated since")
        self.raw_labels = labels
        self.raw_scene, self.raw_action = samples["scene"], samples["action"]
        rows, variant, row_labels = np.arange(len(labels)), np.zeros(len(labels), int), labels
        if self.bank is not None:
            rows, variant, row_labels = self._other_targets(samples["scene"], labels, after)
        kept = prune_indices(row_labels, config.prune)  # by the gain itself, whatever the baseline
        if config.label_baseline == "state":
            # A state is a scene towards one target.
            _, state = np.unique(np.column_stack([samples["scene"][rows], variant]), axis=0, return_inverse=True)
            state = state.ravel()
            sums, counts = np.bincount(state, row_labels), np.bincount(state)
            row_labels = row_labels - (sums / np.maximum(counts, 1))[state].astype(np.float32)
        self.scene = samples["scene"][rows][kept]
        self.variant = variant[kept]
        self.action = samples["action"][rows][kept].astype(np.float32)
        self.label = row_labels[kept]
        scene_ids = np.unique(self.scene)
        val_scenes = set(scene_ids[held_out(self.scene_seed[scene_ids], config.val_fraction, config.seed)].tolist())
        self.val_seeds = sorted(int(self.scene_seed[i]) for i in val_scenes)
        is_val = np.array([s in val_scenes for s in self.scene], bool)
        self.train_idx = np.flatnonzero(~is_val)
        self.val_idx = np.flatnonzero(is_val)

    def _other_targets(self, scene: np.ndarray, labels: np.ndarray, after: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every pull towards the paper's pose (its stored label), and each pull whose after-mask the store
        kept towards each other target too: the IoU change computed from the masks before and after."""
        rows, variant, out = [np.arange(len(labels))], [np.zeros(len(labels), int)], [labels]
        kept = np.flatnonzero(after.any(axis=(1, 2)))
        # Every pull's label towards each target before pruning (NaN without an after-mask): the ranking check.
        self.raw_variant_labels = {0: labels}
        for v in range(1, self.bank.shape[1]):
            raw = np.full(len(labels), np.nan, np.float32)
            for part in np.array_split(kept, max(1, len(kept) // 4096)):
                target = self.bank[scene[part], v]
                before = self.mask[scene[part]]
                raw[part] = _iou(after[part], target) - _iou(before, target)
            self.raw_variant_labels[v] = raw
            rows.append(kept)
            variant.append(np.full(len(kept), v))
            out.append(raw[kept])
        return np.concatenate(rows), np.concatenate(variant), np.concatenate(out)

    @property
    def random_target_variants(self) -> range:
        """The bank's random targets of each scene (1..); empty without a target-conditioned bank."""
        return range(1, self.bank.shape[1]) if self.bank is not None else range(0)

    def _target(self, scene: int, variant: int) -> np.ndarray | None:
        if self.bank is not None:
            return self.bank[scene, variant]
        return self.target[scene] if self.target is not None else None

    def network_images(self, scenes: np.ndarray, variant: int = 0) -> np.ndarray:
        """(N, H, W, C) uint8 network inputs of whole scenes: the image, and for a target-conditioned model
        the scene's target ``variant`` (0: the paper's pose, which the stored labels are towards) as the
        fourth channel."""
        if self.bank is None:
            return self.rgb[scenes]
        target = (self.bank[scenes, variant] * 255).astype(np.uint8)[..., None]
        return np.concatenate([self.rgb[scenes], target], axis=-1)

    def groups(self, idx: np.ndarray) -> list[np.ndarray]:
        """``idx`` split into one array per (scene, target), in that order."""
        idx = np.asarray(idx)
        key = self.scene * (1 + int(self.variant.max(initial=0))) + self.variant
        order = idx[np.argsort(key[idx], kind="stable")]
        cuts = np.flatnonzero(np.diff(key[order])) + 1
        return np.split(order, cuts) if len(order) else []

    def _augmented(self, scene: int, variant: int, action: np.ndarray, rng: np.random.Generator | None,
                   rotations: bool, alignment: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
        rgb, mask, target = self.rgb[scene], self.mask[scene], self._target(scene, variant)
        if self.conditioned:
            return self._augmented_with_target(rgb, mask, target, action, rng, rotations)
        if rng is None:
            return rgb, mask, action, target
        if alignment:
            if rng.random() < 0.5:
                rgb, mask, action = mirror_top_bottom(rgb, mask, action)
                target = target[::-1] if target is not None else None
        else:
            rgb, mask, action = augment(rgb, mask, action, rng, rotations)
        rgb = colour_jitter(rgb[None], rng)[0]
        return (np.ascontiguousarray(rgb), np.ascontiguousarray(mask), action,
                np.ascontiguousarray(target) if target is not None else None)

    @staticmethod
    def _augmented_with_target(rgb, mask, target, action, rng, rotations):
        """The target rides as a fourth channel, so mirrors and turns move it with the scene."""
        stacked = np.concatenate([rgb, (target * 255).astype(np.uint8)[..., None]], axis=-1)
        if rng is None:
            return stacked, mask, action, target
        area = int(target.sum())
        for turn in (rotations, False):
            out_rgb, out_mask, out_action = augment(stacked, mask, action, rng, turn)
            out_target = out_rgb[..., 3] > 127
            if abs(int(out_target.sum()) - area) <= MAX_TARGET_CHANGE * area:
                break
        out_rgb = np.concatenate([colour_jitter(out_rgb[None, ..., :3], rng)[0],
                                  (out_target * 255).astype(np.float32)[..., None]], axis=-1)
        return np.ascontiguousarray(out_rgb), np.ascontiguousarray(out_mask), out_action, np.ascontiguousarray(out_target)

    def scene_batch(self, groups: list[np.ndarray], rng: np.random.Generator | None, score_scale: float,
                    rotations: bool = True, alignment: bool = False) -> dict[str, torch.Tensor]:
        """One augmented copy of each group's image, and every pull of it.

        ``image`` maps each pull to its image, so the network runs once per
        image and its maps are gathered per pull; the labels' geometry
        follows that image's own mirror and turn.
        """
        rgbs, masks, targets, actions, labels, image = [], [], [], [], [], []
        for j, g in enumerate(groups):
            scene, variant = int(self.scene[g[0]]), int(self.variant[g[0]])
            rgb, mask, action, target = self._augmented(scene, variant, self.action[g].copy(), rng, rotations,
                                                        alignment)
            rgbs.append(rgb)
            masks.append(mask)
            targets.append(target)
            actions.append(action)
            labels.append(self.label[g] * score_scale)
            image.append(np.full(len(g), j))
        image_idx = torch.from_numpy(np.concatenate(image))
        out = {
            "rgb": torch.from_numpy(np.stack(rgbs).astype(np.float32)).permute(0, 3, 1, 2),
            "mask": torch.from_numpy(np.stack(masks))[image_idx],
            "action": torch.from_numpy(np.concatenate(actions).astype(np.float32)),
            "label": torch.from_numpy(np.concatenate(labels).astype(np.float32)),
            "image": image_idx,
        }
        if targets[0] is not None:
            out["target"] = torch.from_numpy(np.stack(targets))[image_idx]
        return out

    def batch(self, idx: np.ndarray, rng: np.random.Generator | None, score_scale: float,
              rotations: bool = True, alignment: bool = False) -> dict[str, torch.Tensor]:
        parts = [self._augmented(int(self.scene[i]), int(self.variant[i]), self.action[i].copy(), rng, rotations,
                                 alignment) for i in idx]
        out = {
            "rgb": torch.from_numpy(np.stack([p[0] for p in parts]).astype(np.float32)).permute(0, 3, 1, 2),
            "mask": torch.from_numpy(np.stack([p[1] for p in parts])),
            "action": torch.from_numpy(np.stack([p[2] for p in parts]).astype(np.float32)),
            "label": torch.from_numpy(self.label[idx] * score_scale),
        }
        if parts and parts[0][3] is not None:
            out["target"] = torch.from_numpy(np.stack([p[3] for p in parts]))
        return out


def _after_masks(stores: Sequence[DataStore]) -> np.ndarray:
    """(N, H, W) the mask after each sample's pull, in the order ``read_stores`` joins the samples; all False
    for a store that did not keep them."""
    parts = []
    for store in stores:
        if store.has_after_masks:
            parts.append(store.read_after_masks())
        else:
            parts.append(np.zeros((store.n_samples, *store.image_shape), bool))
    return np.concatenate(parts)


def _iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of each pair of masks (N, H, W)."""
    union = (a | b).sum(axis=(1, 2))
    return np.where(union > 0, (a & b).sum(axis=(1, 2)) / np.maximum(union, 1), 0.0)


@dataclass(frozen=True)
class Ranking:
    """How well the score ranks a state's labelled pulls (every pull, before pruning)."""

    states: int
    within_001: float  # share of states whose best-scored pull gains within 0.01 of the state's best
    regret: float  # mean of (best gain - gain of the best-scored pull)
    chance_within_001: float  # the same share for a pull drawn at random from the state's


def ranking(net: torch.nn.Module, data: "TrainingData", scenes: np.ndarray, batch: int = 32,
            variant: int = 0) -> Ranking:
    """Rank each state's labelled pulls by the network's score at their start pixels.

    ``variant``: for a target-conditioned model, towards which of each scene's targets (0 the paper's pose,
    the stored labels; others the labels computed from the after-masks, states that kept them only)."""
    labels = data.raw_labels if variant == 0 else data.raw_variant_labels[variant]
    if variant:
        scenes = np.array([s for s in scenes if np.isfinite(labels[data.raw_scene == s]).all()], int)
    with torch.inference_mode():
        scores = np.concatenate([predict_maps(net, data.network_images(scenes[i : i + batch], variant))["score"]
                                 for i in range(0, len(scenes), batch)]) if len(scenes) else np.zeros((0, 1, 1))
    h, w = scores.shape[1:] if len(scenes) else (1, 1)
    pairs = []
    for score, scene in zip(scores, scenes):
        rows = np.flatnonzero(data.raw_scene == scene)
        x = np.clip(np.round(data.raw_action[rows, 0]).astype(int), 0, w - 1)
        y = np.clip(np.round(data.raw_action[rows, 1]).astype(int), 0, h - 1)
        pairs.append((score[y, x], labels[rows]))
    return ranking_of(pairs)


def ranking_of(states: Iterable[tuple[np.ndarray, np.ndarray]]) -> Ranking:
    """``Ranking`` from each state's (values of its labelled pulls, their gains); a NaN value is never chosen."""
    hits, regrets, chance = [], [], []
    for values, gains in states:
        if len(gains) < 2:
            continue
        chosen = gains[int(np.argmax(np.nan_to_num(values, nan=-np.inf)))]
        hits.append(chosen >= gains.max() - 0.01)
        regrets.append(gains.max() - chosen)
        chance.append(np.mean(gains >= gains.max() - 0.01))
    n = len(hits)
    return Ranking(n, float(np.mean(hits)) if n else float("nan"), float(np.mean(regrets)) if n else float("nan"),
                   float(np.mean(chance)) if n else float("nan"))


def random_target_ranking(net: torch.nn.Module, data: "TrainingData", scenes: np.ndarray) -> Ranking:
    """``ranking`` towards every random target of the scenes (a target-conditioned model), pooled."""
    parts = [ranking(net, data, scenes, variant=v) for v in data.random_target_variants]
    n = sum(p.states for p in parts)
    if not n:
        return Ranking(0, float("nan"), float("nan"), float("nan"))
    mean = lambda key: float(sum(getattr(p, key) * p.states for p in parts if p.states) / n)  # noqa: E731
    return Ranking(n, mean("within_001"), mean("regret"), mean("chance_within_001"))


def epoch_lr(config: TrainConfig, epoch: int) -> float:
    """The learning rate of 0-based ``epoch``."""
    if config.lr_schedule == "constant":
        return config.lr
    if config.lr_schedule == "cosine":
        return config.lr * 0.5 * (1.0 + math.cos(math.pi * epoch / max(config.epochs, 1)))
    raise ConfigError(f"unknown lr_schedule {config.lr_schedule!r}; use cosine or constant")


def _device() -> torch.device:
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def _epoch(net, data, idx, config, optimizer, rng, stack: StackConfig) -> dict[str, float]:
    training = optimizer is not None
    net.train(training)
    sums: dict[str, float] = {}
    batches = 0
    field = network_spec(config.model).pixel_field
    grouped = config.group_by_scene and field
    units: list = data.groups(idx) if grouped else list(idx)
    order = rng.permutation(len(units)) if training else np.arange(len(units))
    for start in range(0, len(order), config.batch_size):
        chosen = order[start : start + config.batch_size]
        aug_rng = rng if training else None
        if grouped:
            b = data.scene_batch([units[i] for i in chosen], aug_rng, config.score_scale, config.rotations,
                                 config.alignment)
        else:
            b = data.batch(np.asarray(units)[chosen], aug_rng, config.score_scale, config.rotations, config.alignment)
        device = next(net.parameters()).device
        b = {k: v.to(device) for k, v in b.items()}
        with torch.set_grad_enabled(training):
            if not field:
                terms = spatial_action_map_loss(net, b["rgb"], b["mask"], b["action"], b["label"], stack,
                                                config.loss.lambda_b)
            else:
                out = net(b["rgb"])
                if grouped:
                    out = {k: v[b["image"]] for k, v in out.items()}
                terms = action_field_loss(out, b["mask"], b["action"], b["label"], net.config.d_base_px, config.loss,
                                          b.get("target"), b.get("image"))
        if training:
            optimizer.zero_grad()
            terms["total"].backward()
            optimizer.step()
        for k, v in terms.items():
            sums[k] = sums.get(k, 0.0) + float(v.detach())
        batches += 1
    return {k: v / max(batches, 1) for k, v in sums.items()}


def train(
    store_path: Path | Sequence[Path],
    out_dir: Path,
    config: TrainConfig = TrainConfig(),
    network: NetworkConfig | None = None,
    backbone_weights: Path | None = None,
    resume: bool = True,
    progress: Callable[[str], None] = print,
    init_from: Path | None = None,
    target_provider: TargetProvider | None = None,
    target_bank: TargetBank | None = None,
) -> Path:
    """Train, checkpointing each epoch into ``out_dir``; returns the last checkpoint.

    ``init_from`` starts from another checkpoint's weights (e.g. the shipped
    model) with a fresh optimizer and schedule: fine-tuning on more or other
    data. A run already in ``out_dir`` resumes instead.
    """
    if init_from is not None and backbone_weights is not None:
        raise ConfigError("give either --init-from (a whole network) or --backbone-weights (its encoder), not both")
    epoch_lr(config, 0)  # refuses an unknown schedule before any work
    torch.manual_seed(config.seed)
    torch.set_num_threads(config.threads)
    store_paths = [Path(store_path)] if isinstance(store_path, (str, Path)) else [Path(p) for p in store_path]
    stores = [DataStore.open(path) for path in store_paths]
    h, w = stores[0].image_shape
    data = TrainingData(stores, config, target_provider, target_bank)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    last = out_dir / "last.pt"
    history: list[dict] = []
    start_epoch = 0
    started_from = str(init_from) if init_from is not None else None
    stack = StackConfig()  # the spatial action map's copies; a resumed run keeps the ones it began with
    if resume and last.exists():
        net, payload = load_checkpoint(last, kind=config.model)
        if not network_spec(config.model).pixel_field:
            stack = StackConfig.from_checkpoint(payload["extra"].get("stack", {}))
        history = payload["extra"].get("history", [])
        start_epoch = int(payload["extra"].get("epoch", 0))
        started_from = payload["extra"].get("init_from")  # what the run began from, not this call's option
        optimizer = torch.optim.AdamW(net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
        progress(f"resuming from {last} after epoch {start_epoch}")
    else:
        kind = network_class(config.model)  # refuses an unknown model
        if init_from is not None:
            if config.network:
                raise ConfigError(f"--init-from {init_from} brings its own network; drop the config's [network] section")
            net, _ = load_checkpoint(init_from, kind=config.model)
            progress(f"starting from the weights of {init_from}")
        else:
            net = kind(network or NetworkConfig.from_dict({**config.network, "width": w, "height": h}))
        if backbone_weights is not None:
            keys = load_backbone_weights(net, backbone_weights)
            progress(f"loaded {len(keys)} backbone tensors from {backbone_weights}")
        if config.conditioned and not net.config.target_input:
            net = with_target_input(net)  # the target channel's weights start at zero
        optimizer = torch.optim.AdamW(net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    net.to(_device())
    if resume and last.exists() and "optimizer" in payload:
        optimizer.load_state_dict(payload["optimizer"])  # after the move, so its state sits on the same device
    if (net.config.height, net.config.width) != (h, w):
        raise ConfigError(f"the network is {net.config.width}x{net.config.height} px but the data is {w}x{h} px; "
                          "start from a checkpoint trained at the data's resolution, or from scratch")
    write_label_histogram(out_dir / "labels.png", data.raw_labels, data.label, config.label)
    progress(
        f"{len(data.raw_labels)} samples, {len(data.label)} after pruning (label distribution: {out_dir / 'labels.png'}); "
        f"{len(data.train_idx)} train / {len(data.val_idx)} validation (held-out scenes)"
    )
    rng = np.random.default_rng(config.seed + start_epoch)
    # The same 4 held-out scenes every epoch, so the pictures compare (the baseline has no per-pixel pull).
    field = network_spec(config.model).pixel_field
    map_scenes = np.unique(data.scene[data.val_idx])[:4] if field else np.zeros(0, int)
    # The field's outwardness on the rim of up to 32 held-out scenes: a diagnostic (policies/map_figure.py).
    rim_scenes = np.unique(data.scene[data.val_idx])[:32] if field else np.zeros(0, int)
    # Every held-out state with two or more labelled pulls: does the score rank them?
    val_states = np.unique(data.raw_scene[np.isin(data.scene_seed[data.raw_scene], data.val_seeds)])
    rank_scenes = val_states if field else np.zeros(0, int)
    t_start = time.perf_counter()
    for epoch in range(start_epoch, config.epochs):
        t0 = time.perf_counter()
        lr = epoch_lr(config, epoch)
        for group in optimizer.param_groups:
            group["lr"] = lr
        tr = _epoch(net, data, data.train_idx, config, optimizer, rng, stack)
        va = _epoch(net, data, data.val_idx, config, None, rng, stack) if len(data.val_idx) else {}
        row = {"epoch": epoch + 1, "seconds": time.perf_counter() - t0, "lr": lr,
               **{f"train_{k}": v for k, v in tr.items()}, **{f"val_{k}": v for k, v in va.items()}}
        if len(rim_scenes):
            row["val_edge_outwardness"] = edge_outwardness(predict_maps(net, data.network_images(rim_scenes)),
                                                           data.mask[rim_scenes])
        if len(rank_scenes):
            ranked = ranking(net, data, rank_scenes)
            row.update(val_rank_states=ranked.states, val_rank_within_001=ranked.within_001,
                       val_rank_regret=ranked.regret, val_rank_chance=ranked.chance_within_001)
            if data.random_target_variants:
                ranked = random_target_ranking(net, data, rank_scenes)
                row.update(val_rank_random_states=ranked.states, val_rank_random_within_001=ranked.within_001,
                           val_rank_random_chance=ranked.chance_within_001)
        history.append(row)
        extra = {"epoch": epoch + 1, "history": history, "stack": asdict(stack), "train_config": _jsonable(asdict(config)),
                 "data": {"store": ", ".join(map(str, store_paths)), "samples": int(len(data.raw_labels)),
                          "kept": int(len(data.label)), "scenes": int(sum(s.n_scenes for s in stores)),
                          "seeds": int(len(np.unique(data.scene_seed[data.raw_scene]))),
                          "physics_version": stores[0].physics_version,
                          "validation_seeds": data.val_seeds}}
        if started_from is not None:
            extra["init_from"] = started_from
        save_checkpoint(last, net, extra, optimizer=optimizer)
        write_curves(out_dir, history)
        if len(map_scenes):
            write_map_figure(net, data.network_images(map_scenes), data.mask[map_scenes], out_dir / "val_maps.png", f"epoch {epoch + 1}")
        rim = f"  rim outwardness {row['val_edge_outwardness']:+.2f}" if "val_edge_outwardness" in row else ""
        if "val_rank_within_001" in row:
            rim += (f"  best-scored pull within 0.01 of the best on {row['val_rank_within_001']:.0%} of "
                    f"{row['val_rank_states']} states (chance {row['val_rank_chance']:.0%})")
        if row.get("val_rank_random_states"):
            rim += (f", towards random targets on {row['val_rank_random_within_001']:.0%} of "
                    f"{row['val_rank_random_states']} (chance {row['val_rank_random_chance']:.0%})")
        progress(f"epoch {epoch + 1}/{config.epochs}  train {tr['total']:.5f}  val {va.get('total', float('nan')):.5f}{rim}  "
                 f"({row['seconds']:.0f} s)")
    progress(f"trained in {time.perf_counter() - t_start:.0f} s")
    return last


def _jsonable(d):
    if isinstance(d, dict):
        return {k: _jsonable(v) for k, v in d.items()}
    if isinstance(d, (list, tuple)):
        return [_jsonable(v) for v in d]
    return d


def write_label_histogram(path: Path, raw: np.ndarray, kept: np.ndarray, label: str) -> None:
    """The label distribution before and after pruning, for a person to check the pruning."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.6))
    lo, hi = np.percentile(raw, [0.5, 99.5]) if len(raw) else (0.0, 1.0)
    bins = np.linspace(lo, hi, 61)
    ax.hist(np.clip(raw, lo, hi), bins=bins, alpha=0.55, label=f"generated ({len(raw)})")
    ax.hist(np.clip(kept, lo, hi), bins=bins, alpha=0.75, label=f"after pruning ({len(kept)})")
    ax.axvline(0.0, color="k", lw=0.8)
    ax.set_xlabel(label)
    ax.set_ylabel("samples")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def write_curves(out_dir: Path, history: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = sorted({k for row in history for k in row})
    with (out_dir / "loss_curves.csv").open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=keys)
        writer.writeheader()
        writer.writerows(history)
    # A panel per loss term the run has (the baseline has no angle term), then the rim diagnostic.
    terms = [t for t in ("total", "L_a", "L_angle") if f"train_{t}" in keys or f"val_{t}" in keys]
    rim = "val_edge_outwardness" in keys
    panels = len(terms) + rim
    fig, axes = plt.subplots(1, panels, figsize=(4.3 * panels, 3.6), squeeze=False)
    axes = axes[0]
    epochs = [r["epoch"] for r in history]
    for ax, term in zip(axes, terms):
        for split in ("train", "val"):
            key = f"{split}_{term}"
            if key in keys:
                ax.plot(epochs, [r.get(key, np.nan) for r in history], label=split)
        ax.set_title(term)
        ax.set_xlabel("epoch")
        ax.set_yscale("log")
        ax.legend()
    if rim:
        ax = axes[len(terms)]
        ax.plot(epochs, [r.get("val_edge_outwardness", np.nan) for r in history], color="tab:green")
        ax.set_title("pull field outwardness on the rim (val)")
        ax.set_xlabel("epoch")
        ax.set_ylim(-1, 1)
    fig.tight_layout()
    fig.savefig(out_dir / "loss_curves.png", dpi=90)
    plt.close(fig)
