"""Training the action-field network (or the spatial-action-map baseline) on the simulated data.

The loop: epochs over ``TrainingData`` (``policies/training_data.py``), a checkpoint each epoch (a killed run
resumes), loss curves, the held-out maps and the score's ranking of held-out states (``policies/ranking.py``).
"""

from __future__ import annotations

import csv
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from drivers.errors import ConfigError
from policies.checkpoint import load_checkpoint, save_checkpoint
from policies.losses import action_field_loss
from policies.map_figure import edge_outwardness, predict_maps, write_map_figure
from policies.network import (NetworkConfig, load_backbone_weights, with_height_input, with_target_input,
                              without_height_input)
from policies.ranking import random_target_ranking, ranking
from policies.registry import network_class, network_spec
from policies.spatial_action_map import StackConfig, spatial_action_map_loss
from policies.store import DataStore
from policies.train_config import TrainConfig
from policies.training_data import TargetBank, TargetProvider, TrainingData


def epoch_lr(config: TrainConfig, epoch: int) -> float:
    """The learning rate of 0-based ``epoch``."""
    if config.lr_schedule == "constant":
        return config.lr
    if config.lr_schedule == "cosine":
        return config.lr * 0.5 * (1.0 + math.cos(math.pi * epoch / max(config.epochs, 1)))
    raise ConfigError(f"unknown lr_schedule {config.lr_schedule!r}; use cosine or constant")


def _device() -> torch.device:
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def cpu_has_native_bf16() -> bool:
    """Whether this CPU multiplies bf16 in hardware (AMX or AVX-512 BF16). Without either, torch emulates
    bf16 and a training step runs about ten times slower than in fp32 (a 2-core AVX2 EPYC,
    `bench/train_precision.py`). Asked of torch, which runs the training, not of OpenVINO as
    ``policies.inference.cpu_has_bf16`` is: training must not need the inference runtime installed."""
    probes = ("_is_amx_tile_supported", "_is_avx512_bf16_supported")
    return any(getattr(torch.cpu, name, lambda: False)() for name in probes)


BF16_EMULATED_WARNING = ("warning: bf16 autocast asked for, but this CPU has no bf16 matrix units (AMX or "
                         "AVX-512 BF16): torch emulates bf16 and a training step runs about 10x slower than in fp32; "
                         "stop it and train with --fp32")


def _autocast(config: TrainConfig, device: torch.device) -> torch.autocast:
    """bf16 autocast of the forward pass where the config asks for it and the network runs on the CPU."""
    return torch.autocast("cpu", dtype=torch.bfloat16, enabled=config.bf16 and device.type == "cpu")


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
                with _autocast(config, device):  # the baseline's loss runs its network inside: all of it autocast
                    terms = spatial_action_map_loss(net, b["rgb"], b["mask"], b["action"], b["label"], stack,
                                                    config.loss.lambda_b)
                terms = {k: v.float() for k, v in terms.items()}
            else:
                with _autocast(config, device):
                    out = net(b["rgb"])
                out = {k: v.float() for k, v in out.items()}  # the losses in fp32: labels are a few hundredths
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


def _stores_as_begun(stores: list[DataStore], store_paths: list[Path], recorded: dict, last: Path,
                     progress: Callable[[str], None]) -> list[DataStore]:
    """The stores as the run in ``last`` began on them (``recorded``: its checkpoint's data): a store that has
    grown since is read to the scenes it held then, so that every epoch of one run trains on the same samples."""
    began_on = recorded.get("store")
    if began_on is not None and [Path(p).name for p in began_on.split(", ")] != [p.name for p in store_paths]:
        raise ConfigError(f"{last} is a run on {began_on}; resume it with those --data stores, in that order, "
                          "or train into another --out")
    per_store = recorded.get("scenes_per_store")
    if per_store is None:  # a run from before the counts were kept: it resumes on the stores as they are
        progress("this run did not record its stores' sizes; it resumes on the stores as they are now")
        return stores
    grown = [f"{s.path} ({s.n_scenes - n} scenes since)" for s, n in zip(stores, per_store) if s.n_scenes > n]
    if grown:
        progress(f"resuming on the scenes the run began with; not reading what was added since: {', '.join(grown)}")
    return [s.first_scenes(int(n)) for s, n in zip(stores, per_store)]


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
    if config.bf16 and _device().type == "cpu" and not cpu_has_native_bf16():
        progress(BF16_EMULATED_WARNING)
    torch.manual_seed(config.seed)
    torch.set_num_threads(config.threads)
    store_paths = [Path(store_path)] if isinstance(store_path, (str, Path)) else [Path(p) for p in store_path]
    stores = [DataStore.open(path) for path in store_paths]
    h, w = stores[0].image_shape
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    last = out_dir / "last.pt"
    resuming = resume and last.exists()
    history: list[dict] = []
    start_epoch = 0
    started_from = str(init_from) if init_from is not None else None
    stack = StackConfig()  # the spatial action map's copies; a resumed run keeps the ones it began with
    if resuming:
        net, payload = load_checkpoint(last, kind=config.model)
        stores = _stores_as_begun(stores, store_paths, payload["extra"].get("data", {}), last, progress)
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
            net, payload = load_checkpoint(init_from, kind=config.model)
            if payload.get("members"):
                raise ConfigError(f"--init-from {init_from} is an ensemble of {payload['members']} models; start "
                                  "from one of the checkpoints it was made of")
            progress(f"starting from the weights of {init_from}")
        else:
            net = kind(network or NetworkConfig.from_dict({**config.network, "width": w, "height": h,
                                                           "height_input": config.height_input}))
        if backbone_weights is not None:
            keys = load_backbone_weights(net, backbone_weights)
            progress(f"loaded {len(keys)} backbone tensors from {backbone_weights}")
        if config.conditioned and not net.config.target_input:
            net = with_target_input(net)  # the target channel's weights start at zero
        if config.height_input and not net.config.height_input:
            net = with_height_input(net)  # so do the height channel's
        elif not config.height_input and getattr(net.config, "height_input", False):
            net = without_height_input(net)
            progress("the starting model reads the cloth's height and this run does not: it starts from what the "
                     "model gives a flat cloth (its height channel dropped); add --height-input to keep it")
        optimizer = torch.optim.AdamW(net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    reads_height = getattr(net.config, "height_input", False)  # the spatial action map's config has no such key
    if reads_height != config.height_input:
        raise ConfigError(f"the network {'reads' if reads_height else 'does not read'} the height channel; train it "
                          f"{'with' if reads_height else 'without'} --height-input")
    data = TrainingData(stores, config, target_provider, target_bank)
    net.to(_device())
    if resuming and "optimizer" in payload:
        optimizer.load_state_dict(payload["optimizer"])  # after the move, so its state sits on the same device
    if (net.config.height, net.config.width) != (h, w):
        raise ConfigError(f"the network is {net.config.width}x{net.config.height} px but the data is {w}x{h} px; "
                          "start from a checkpoint trained at the data's resolution, or from scratch")
    write_label_histogram(out_dir / "labels.png", data.raw_labels, data.label, config.label_name)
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
                          "scenes_per_store": [int(s.n_scenes) for s in stores],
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
