"""What a training run is told: its settings (``TrainConfig``), read from TOML with command-line overrides."""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

from drivers.config import build_config
from drivers.errors import ConfigError
from policies.losses import LossWeights
from policies.network import NetworkConfig

DEFAULT_CONFIG = Path(__file__).resolve().parents[1] / "configs" / "train_default.toml"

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
    # The forward pass under bf16 autocast on the CPU (matrix units: AMX, or AVX-512 BF16), the losses in
    # fp32 on its outputs; a step 1.75x as fast on AVX-512 BF16 (bench/train_precision.py).
    bf16: bool = False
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
    # Alignment only: each pull's label is its IoU change plus this weight times its coverage change (projected
    # area). The IoU change is zero for most pulls of a crumple that does not yet overlap its target, and
    # flattening pays in IoU only pulls later; 0: the IoU change alone (the paper's label).
    coverage_weight: float = 0.0
    # The action field also reads the cloth's height above the table (policies/network.height_channel) from
    # stores that keep height maps; a model started from one without the channel gets it with zero weights.
    height_input: bool = False

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 1 or self.threads < 1:
            raise ConfigError(f"epochs {self.epochs}, batch_size {self.batch_size} and threads {self.threads} "
                              "must each be at least 1")
        if not (self.lr >= 0 and self.weight_decay >= 0):  # lr 0 keeps the weights (a check of a start)
            raise ConfigError(f"lr {self.lr} and weight_decay {self.weight_decay} must each be 0 or more")
        if not 0.0 < self.val_fraction < 1.0:
            raise ConfigError(f"val_fraction {self.val_fraction} must lie in (0, 1): some scenes train, some validate")
        if self.label_baseline not in ("none", "state"):
            raise ConfigError(f"label_baseline {self.label_baseline!r} is not none or state")
        if not 0.0 < self.data_fraction <= 1.0:
            raise ConfigError(f"data_fraction {self.data_fraction} must lie in (0, 1]")
        if self.max_seeds < 0:
            raise ConfigError(f"max_seeds {self.max_seeds} must be 0 (all) or a count of scene seeds")
        if self.coverage_weight < 0 or (self.coverage_weight and self.label != "iou_delta"):
            raise ConfigError(f"coverage_weight {self.coverage_weight} must be 0, or positive with label = "
                              "\"iou_delta\" (alignment: the coverage change added to the IoU change)")
        if self.label not in LABELS:
            raise ConfigError(f"unknown label {self.label!r}; use view_coverage_delta or coverage_delta (smoothing: "
                              "the coverage the camera sees, or the projected area), or iou_delta (alignment)")
        if self.conditioned and (self.label != "iou_delta" or self.model != "action_field"):
            raise ConfigError("a target-conditioned model is an action field trained for alignment (label iou_delta)")
        if self.height_input and (self.model != "action_field" or self.conditioned):
            raise ConfigError("height_input is for the action field of one target or of smoothing, not for "
                              f"{'a target-conditioned model' if self.conditioned else self.model}")
        if self.target_variants < 1:
            raise ConfigError(f"target_variants {self.target_variants} must be at least 1 (the paper's pose)")

    @property
    def label_name(self) -> str:
        """What a pull is labelled with, as a figure's axis names it."""
        return f"{self.label} + {self.coverage_weight:g} coverage_delta" if self.coverage_weight else self.label

    @property
    def alignment(self) -> bool:
        """Trained for one target pose: only the top-bottom mirror keeps a pull's IoU label (the target,
        neck to the image's right, is its own mirror image top to bottom); turns and left-right mirrors do not.
        A target-conditioned model sees its target, which turns and mirrors with the scene."""
        return self.label == "iou_delta" and not self.conditioned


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
