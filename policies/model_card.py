"""The model card that ships beside a checkpoint: what it was trained on, how, and how it did.

Everything in it is read from the checkpoint's own record (data, configs,
per-epoch history) and from evaluation folders written by `robot-app eval`,
so the card cannot drift from the run that made it.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from policies.store import recorded_physics_version

# What `robot-app train` leaves beside its checkpoint that a reader of the card wants to see.
TRAINING_FIGURES = ("labels.png", "loss_curves.png", "loss_curves.csv", "val_maps.png")


def copy_training_figures(run_dir: Path, dest_dir: Path) -> list[Path]:
    """Copy the training run's figures next to the shipped checkpoint; returns the copies."""
    copies = []
    for name in TRAINING_FIGURES:
        if (Path(run_dir) / name).exists():
            dest_dir.mkdir(parents=True, exist_ok=True)
            copies.append(Path(shutil.copy2(Path(run_dir) / name, dest_dir / name)))
    return copies


def _pruning_words(prune: dict) -> str:
    """What the pruning did, from its configuration."""
    negatives = "negatives dropped" if prune.get("drop_negative", True) else "negatives kept"
    share = float(prune.get("keep_low_fraction", 0.3))
    low = (f"{1 - share:.0%} of the gains under {prune.get('low_threshold', 0.005)} dropped" if share < 1.0
           else "no down-sampling")
    return f"{negatives}, {low}"


def _rows_words(cfg: dict) -> str:
    return "(pull, target) pairs" if cfg.get("conditioned") else "pulls"


def _training_section(extra: dict, network: dict) -> list[str]:
    history = extra.get("history", [])
    data = extra.get("data", {})
    cfg = extra.get("train_config", {})
    seconds = sum(float(r.get("seconds", 0.0)) for r in history)
    last = history[-1] if history else {}
    lines = [
        "## Training",
        "",
        f"- data: `{data.get('store', '?')}`: {data.get('scenes', '?')} scenes, {data.get('samples', '?')} labelled pulls, "
        f"{data.get('kept', '?')} {_rows_words(cfg)} after pruning ({_pruning_words(cfg.get('prune', {}))}), made with "
        f"physics version {recorded_physics_version(data)}",
        *([f"- alignment to any target: the target mask is the fourth input channel; each scene whose store kept "
           f"the masks after its pulls is trained towards the paper's pose and {cfg.get('target_variants', 1) - 1} "
           "random poses it fits at (labels computed from those masks), the others towards the paper's pose"]
          if cfg.get("conditioned") else []),
        *(["- input: the colour image and the cloth's height above the table (from the depth image, half-millimetre "
           "steps; the trial measures it from the table plane of the cell's calibration)"]
          if network.get("height_input") else []),
        f"- epochs: {extra.get('epoch', len(history))}; epoch wall time {seconds:.0f} s ({seconds / 60:.1f} min) in all; "
        f"{cfg.get('threads', '?')} CPU threads in the last session of the run",
        f"- last epoch: train loss {last.get('train_total', float('nan')):.4f}, "
        f"validation loss {last.get('val_total', float('nan')):.4f} (held-out scenes)",
        f"- network: {network.get('width')}x{network.get('height')} input, decoder {network.get('decoder_channels')}, "
        f"score heads {network.get('score_channels')}",
        *([f"- fine-tuned: started from the weights of `{extra['init_from']}`; the epochs and time above are this run's alone"]
          if extra.get("init_from") else []),
        *([f"- this file replaced an earlier one (sha256 {extra['replaces']['sha256']}, exported from "
           f"`{extra['replaces']['exported_from']}`): a path above that names this file means those weights"]
          if extra.get("replaces") else []),
        "- training configuration:",
        "",
        "```json",
        json.dumps(cfg, indent=1, sort_keys=True),
        "```",
        "",
    ]
    return lines


# The eval setting that names each kind's weights.
_EVAL_CHECKPOINT_KEY = {"action_field": "checkpoint", "spatial_action_map": "sam_checkpoint"}


def _evaluation_section(eval_dirs: list[Path], kind: str, shipped_name: str) -> list[str]:
    """The evaluations' tables; ``shipped_name`` is the card's checkpoint file (an evaluation of another
    file, the training checkpoint, is said to be one)."""
    key = _EVAL_CHECKPOINT_KEY[kind]
    lines = ["## Evaluation", ""]
    for folder in eval_dirs:
        results = folder / "results.md"
        config = folder / "config.json"
        if not results.exists():
            raise FileNotFoundError(f"{results} does not exist; run `robot-app eval --out {folder}` first")
        settings = json.loads(config.read_text()) if config.exists() else {}
        lines += [f"From `{folder}`" + (f" (config: `{settings}`)" if settings else "") + ":", ""]
        if settings.get(key) and Path(settings[key]).name != shipped_name:
            lines += [f"The {kind} network was evaluated from the training checkpoint `{settings[key]}`; "
                      "this file holds the same weights in fp16.", ""]
        lines += [results.read_text().strip(), ""]
    return lines


def _inference_line(train_config: dict) -> str:
    """How the policy runs this action field: a fixed-target alignment model takes no mirror average,
    since a left-right mirror turns its target into another one (policies/registry.py)."""
    if train_config.get("label") == "iou_delta" and not train_config.get("conditioned"):
        return ("Inference: for alignment to the paper's pose, policy `action_field` runs the one-image pass "
                "(a left-right mirror of the image would mirror the target; docs/alignment.md).")
    return ("Inference: policy `action_field` (the default of `run-trial` and `eval`) averages the field over "
            "the image and its three mirror images, one batch of four; `action_field_single` is the plain "
            "one-image pass (`policies/action_field.py` says why).")


def _ensemble_section(members: list[dict]) -> list[str]:
    if not members:
        return []
    rows = [f"- `{m['from']}`: training seed {m.get('seed')}, {m.get('samples')} labelled pulls" for m in members]
    return ["## Ensemble", "",
            f"The mean of {len(members)} action fields' maps (`policies/ensemble.py`), one network to the runtimes; "
            "the training section below is the first member's.", "", *rows, ""]


def _average_section(members: list[dict]) -> list[str]:
    if not members:
        return []
    rows = [f"- `{m['from']}`: share {m['share']:.3f}, training seed {m.get('seed')}, listwise weight "
            f"{m.get('lambda_rank')}, {m.get('samples')} labelled pulls, started from `{m.get('init_from')}`"
            for m in members]
    return ["## Weight average", "",
            f"The tensor-by-tensor weighted mean of {len(members)} fine-tunes of one start "
            "(`bench/average_checkpoints.py`, a model soup): one network of a single member's size and speed; "
            "the training section below is the last member's.", "", *rows, ""]


def write_model_card(path: Path, checkpoint_name: str, payload: dict, eval_dirs: list[Path] | None = None,
                     figures: list[Path] | None = None) -> Path:
    extra = payload.get("extra", {})
    path = Path(path)
    figure_lines = [f"- `{f.relative_to(path.parent)}`" for f in figures or []]
    lines = [
        f"# Model card: `{checkpoint_name}`",
        "",
        f"Kind: {payload.get('kind', 'action_field')}; exported from `{extra.get('exported_from', '?')}` as fp16.",
        "",
        *([_inference_line(extra.get("train_config", {})), ""]
          if payload.get("kind", "action_field") == "action_field" else []),
        *_ensemble_section(extra.get("ensemble_of", [])),
        *_average_section(extra.get("averaged_from", [])),
        *_training_section(extra, payload.get("network", {})),
        *(["Figures of the training run (label distribution before/after pruning, loss curves, maps on "
           "validation scenes):", "", *figure_lines, ""] if figure_lines else []),
        *(_evaluation_section(eval_dirs, payload.get("kind", "action_field"), checkpoint_name) if eval_dirs else ["## Evaluation", "", "Not evaluated at export.", ""]),
    ]
    path.write_text("\n".join(lines))
    return path
