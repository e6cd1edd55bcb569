"""Does a score rank a state's labelled pulls? The share of held-out states whose best-scored pull gains
within 0.01 of the state's best, against the same share for a pull drawn at random."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
import torch

from policies.map_figure import predict_maps
from policies.training_data import TrainingData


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
