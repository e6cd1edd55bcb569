"""``robot-app train`` and ``export-checkpoint``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from robot_app.long_jobs import stops_cleanly


def train_cmd(
    data: Annotated[list[Path], typer.Option(help="Zarr store written by `robot-app data generate`; repeat to train on several.")],
    out: Annotated[Path, typer.Option(help="Folder for checkpoints and loss curves.")] = Path("runs/train"),
    config: Annotated[Optional[Path], typer.Option(help="TOML config (default configs/train_default.toml).")] = None,
    epochs: Annotated[Optional[int], typer.Option(help="Override [train] epochs.")] = None,
    batch_size: Annotated[Optional[int], typer.Option(help="Override [train] batch_size.")] = None,
    lr: Annotated[Optional[float], typer.Option(help="Override [train] lr.")] = None,
    threads: Annotated[Optional[int], typer.Option(help="Override [train] threads (CPU).")] = None,
    bf16: Annotated[Optional[bool], typer.Option("--bf16/--fp32",
                                                 help="Override [train] bf16: the forward pass under bf16 autocast on the CPU.")] = None,
    label: Annotated[Optional[str], typer.Option(help="view_coverage_delta or coverage_delta (smoothing: the coverage the camera sees, or the projected area) or iou_delta (alignment).")] = None,
    lambda_s: Annotated[Optional[float], typer.Option(help="Shape-loss weight (0 smoothing, 25 alignment).", min=0.0)] = None,
    lambda_rank: Annotated[Optional[float], typer.Option(
        min=0.0, help="Override [loss] lambda_rank: the listwise ranking term's weight over each state's pulls (0: off).")] = None,
    coverage_weight: Annotated[Optional[float], typer.Option(
        min=0.0, help="Override [train] coverage_weight (alignment): add this weight times each pull's coverage change to its IoU label.")] = None,
    model: Annotated[Optional[str], typer.Option(help="action_field (default) or spatial_action_map (the baseline).")] = None,
    height_input: Annotated[Optional[bool], typer.Option(
        "--height-input/--no-height-input",
        help="Override [train] height_input: the action field also reads the cloth's height above the table (stores made with `data expert --heights`).")] = None,
    rotations: Annotated[Optional[bool], typer.Option("--rotations/--no-rotations",
                                                      help="Override [train] rotations (random turns of the scene).")] = None,
    backbone_weights: Annotated[Optional[Path], typer.Option(help="A torchvision resnet18 state dict to start from.")] = None,
    init_from: Annotated[Optional[Path], typer.Option(
        help="Start from this checkpoint's weights (e.g. policies/checkpoints/action_field.pt) with a fresh "
             "optimizer and schedule: fine-tune on more or other data.")] = None,
    resume: Annotated[bool, typer.Option(help="Continue from OUT/last.pt if it exists.")] = True,
    data_fraction: Annotated[Optional[float], typer.Option(help="Train on the first share (0-1] of the store's scene seeds: points of a learning curve.")] = None,
    max_seeds: Annotated[Optional[int], typer.Option(help="Only the store's first N scene seeds (before --data-fraction; 0: all): a learning curve that a growing store does not move.")] = None,
    seed: Annotated[Optional[int], typer.Option(help="Override [train] seed (held-out scenes, first weights, batches, "
                                                "augmentation): another run of the recipe, e.g. an ensemble member.")] = None,
) -> None:
    """Train the action-field network, or the spatial-action-map baseline (CPU, or CUDA when present)."""
    from policies.train import train
    from policies.train_config import load_train_config

    cfg = load_train_config(config, {"epochs": epochs, "batch_size": batch_size, "lr": lr, "threads": threads,
                                     "bf16": bf16, "label": label, "lambda_s": lambda_s,
                                     "lambda_rank": lambda_rank, "coverage_weight": coverage_weight, "model": model,
                                     "height_input": height_input,
                                     "rotations": rotations, "data_fraction": data_fraction,
                                     "max_seeds": max_seeds, "seed": seed})
    from robot_app.datagen import scene_target_bank, scene_targets

    with stops_cleanly(f"{out / 'last.pt'} holds the last finished epoch; the same command continues from it"):
        last = train(data, out, cfg, backbone_weights=backbone_weights, resume=resume, progress=typer.echo,
                     init_from=init_from, target_provider=scene_targets, target_bank=scene_target_bank)
    typer.echo(f"checkpoint {last}; loss curves {out / 'loss_curves.png'}")


def export_checkpoint(
    sources: Annotated[list[Path], typer.Option("--from", help="Training checkpoint (e.g. runs/train/last.pt); "
                                                "repeat to ship the mean of several action fields (an ensemble).")],
    dest: Annotated[Path, typer.Option("--to", help="Where to write the shipping checkpoint.")] = Path("policies/checkpoints/action_field.pt"),
    eval_dir: Annotated[Optional[list[Path]], typer.Option("--eval", help="`robot-app eval` output folders to put in the model card.")] = None,
) -> None:
    """Write a training checkpoint as a shipping one (fp16 weights, no optimizer state) and its model card."""
    from drivers.errors import PolicyError
    from policies.checkpoint import load_checkpoint, save_checkpoint
    from policies.ensemble import ensemble_of_checkpoints
    from policies.model_card import copy_training_figures, write_model_card

    loaded = [load_checkpoint(source) for source in sources]
    net, payload = loaded[0]
    extra = dict(payload["extra"])
    extra["exported_from"] = " + ".join(map(str, sources))
    extra.pop("replaces", None)  # a source that is itself a shipped file: what it replaced is not what dest replaces
    if len(loaded) > 1:
        try:
            net, members = ensemble_of_checkpoints(loaded)
        except PolicyError as exc:
            raise typer.BadParameter(str(exc), param_hint="--from") from None
        # The card's training section is the first member's; each member's own run is named here.
        extra["ensemble_of"] = [{"from": str(s), **m} for s, m in zip(sources, members)]
    replaced = _replaced_checkpoint(dest, extra["exported_from"]) if dest.exists() else None
    if replaced:
        extra["replaces"] = replaced
    save_checkpoint(dest, net, extra, half=True)
    try:
        figures = copy_training_figures(_training_run_dir(sources[0], extra), dest.with_name(dest.stem + "_training"))
        card = write_model_card(dest.with_suffix(".md"), dest.name, {**payload, "extra": extra}, eval_dir, figures)
    except FileNotFoundError as exc:
        raise typer.BadParameter(str(exc), param_hint="--eval") from None
    mean_of = f", the mean of {len(sources)} action fields" if len(sources) > 1 else ""
    typer.echo(f"wrote {dest} ({dest.stat().st_size / 1e6:.1f} MB, fp16, {payload.get('kind', 'action_field')}{mean_of}) and {card}")


def _training_run_dir(source: Path, extra: dict) -> Path:
    """The folder whose training figures belong to the card: a weight average has none of its own, and its
    card's training section is the last member's, so its figures are that member's too."""
    members = extra.get("averaged_from", [])
    return Path(members[-1]["from"]).parent if members else source.parent


def _replaced_checkpoint(dest: Path, exported_from: str) -> dict | None:
    """What the file about to be overwritten was: a fine-tune that started from it names it by path, and once it
    is overwritten only this record says which weights that meant. Exporting the same run again keeps the record
    the file already had."""
    from drivers.errors import PolicyError
    from policies.checkpoint import read_payload
    from policies.inference import file_digest

    try:
        before = read_payload(dest).get("extra", {})
    except PolicyError:
        before = {}  # not a checkpoint robot-app can read: still name its bytes
    if before.get("exported_from") == exported_from:
        return before.get("replaces")
    return {"sha256": file_digest(dest), "exported_from": before.get("exported_from", "?")}
