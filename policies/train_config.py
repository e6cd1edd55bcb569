"""Training configuration from TOML, with command-line overrides."""

from __future__ import annotations

import tomllib
from dataclasses import fields, replace
from pathlib import Path

from drivers.config import build_config
from drivers.errors import ConfigError
from policies.losses import LossWeights
from policies.network import NetworkConfig
from policies.train import PruneConfig, TrainConfig

DEFAULT_CONFIG = Path(__file__).resolve().parents[1] / "configs" / "train_default.toml"


def load_train_config(path: Path | None = None, overrides: dict | None = None) -> TrainConfig:
    path = Path(path) if path else DEFAULT_CONFIG
    try:
        raw = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"training config {path} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"training config {path} is not valid TOML: {exc}") from None
    loss = build_config(LossWeights, raw.get("loss", {}), f"{path} [loss]")
    prune = build_config(PruneConfig, raw.get("prune", {}), f"{path} [prune]")
    network = dict(raw.get("network", {}))
    if {"width", "height"} & set(network):
        raise ConfigError(f"{path} [network]: width and height come from the data's images; remove them")
    build_config(NetworkConfig, network, f"{path} [network]")  # names an unknown key now, not after loading the data
    config = build_config(TrainConfig, {**raw.get("train", {}), "loss": loss, "prune": prune, "network": network},
                          f"{path} [train]")
    overrides = {k: v for k, v in (overrides or {}).items() if v is not None}
    loss_over = {k: overrides.pop(k) for k in list(overrides) if k in {f.name for f in fields(LossWeights)}}
    if loss_over:
        config = replace(config, loss=replace(config.loss, **loss_over))
    return replace(config, **overrides)
