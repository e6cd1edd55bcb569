"""Scene seeds for training and for evaluation never overlap.

Training scenes use seeds [0, 1_000_000); evaluation scenes use seeds from
1_000_000 upwards. Every command that takes seeds checks its split.
"""

from __future__ import annotations

from collections.abc import Iterable

from drivers.errors import ConfigError

TRAIN_SEEDS = range(0, 1_000_000)
EVAL_SEED_START = 1_000_000


def eval_seeds(count: int, offset: int = 0) -> list[int]:
    return list(range(EVAL_SEED_START + offset, EVAL_SEED_START + offset + count))


def check_split(seeds: Iterable[int], split: str) -> None:
    seeds = list(seeds)
    if split == "train":
        bad = [s for s in seeds if s not in TRAIN_SEEDS]
        if bad:
            raise ConfigError(f"training seeds must lie in [0, {EVAL_SEED_START}); {bad[:3]} are evaluation seeds")
    elif split == "eval":
        bad = [s for s in seeds if s < EVAL_SEED_START]
        if bad:
            raise ConfigError(f"evaluation seeds start at {EVAL_SEED_START}; {bad[:3]} are training seeds")
    else:
        raise ValueError(split)
