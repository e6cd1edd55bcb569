"""The stores' labelled pulls in memory for training: joined, pruned as the paper does (negative labels
dropped, low-value ones down-sampled), split into held-out scenes, and batched with augmentation
(``policies/augment.py``: mirrors and turns that move the pull with the scene, colour jitter)."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
import torch

from drivers.errors import ConfigError
from policies.augment import augment, mirror_top_bottom
from policies.network import height_channel
from policies.store import DataStore
from policies.train_config import PruneConfig, TrainConfig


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
    with and without targets reads as having none, and a mix with and without height maps as having none.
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
    # A field that some stores keep and others do not (targets, height maps) is left out of the join: a model
    # that needs heights is refused by TrainingData first, and targets come from target_provider.
    common = set.intersection(*(set(scenes) for scenes, _ in parts))
    for scenes, _ in parts:
        for key in set(scenes) - common:
            scenes.pop(key)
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
        if config.height_input and not all(s.has_heights for s in stores):
            lacking = ", ".join(str(s.path) for s in stores if not s.has_heights)
            raise ConfigError(f"a model that reads the cloth's height trains on stores that keep height maps; {lacking} "
                              "has none: generate with `robot-app data expert --heights`, or train without --height-input")
        scenes, samples = read_stores(stores, target_provider if config.loss.lambda_s > 0 else None)
        # The network's input image: RGB, and the height channel for a model that reads it.
        self.rgb = (np.concatenate([scenes["rgb"], height_channel(scenes["height"])[..., None]], axis=-1)
                    if config.height_input else scenes["rgb"])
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
        # The flattening part of an alignment label: the same towards every target. Not read at weight 0, so
        # that a store's coverage label never touches an IoU label it is not asked to join.
        flattening = (config.coverage_weight * samples["coverage_delta"].astype(np.float32) if config.coverage_weight
                      else np.zeros_like(labels))
        labels = labels + flattening
        self.raw_labels = labels
        self.raw_scene, self.raw_action = samples["scene"], samples["action"]
        rows, variant, row_labels = np.arange(len(labels)), np.zeros(len(labels), int), labels
        if self.bank is not None:
            rows, variant, row_labels = self._other_targets(samples["scene"], labels, after, flattening)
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

    def _other_targets(self, scene: np.ndarray, labels: np.ndarray, after: np.ndarray, flattening: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every pull towards the paper's pose (its stored label), and each pull whose after-mask the store
        kept towards each other target too: the IoU change computed from the masks before and after (plus
        the label's flattening part, which no target changes)."""
        rows, variant, out = [np.arange(len(labels))], [np.zeros(len(labels), int)], [labels]
        kept = np.flatnonzero(after.any(axis=(1, 2)))
        # Every pull's label towards each target before pruning (NaN without an after-mask): the ranking check.
        self.raw_variant_labels = {0: labels}
        for v in range(1, self.bank.shape[1]):
            raw = np.full(len(labels), np.nan, np.float32)
            for part in np.array_split(kept, max(1, len(kept) // 4096)):
                target = self.bank[scene[part], v]
                before = self.mask[scene[part]]
                raw[part] = _iou(after[part], target) - _iou(before, target) + flattening[part]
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
        rgb = np.concatenate([colour_jitter(rgb[None, ..., :3], rng)[0], rgb[..., 3:].astype(np.float32)], axis=-1)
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
