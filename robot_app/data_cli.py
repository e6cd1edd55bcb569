"""``robot-app data``: training data from the simulated cell."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from robot_app.cli_options import VerticesOpt
from robot_app.long_jobs import stops_cleanly

data_app = typer.Typer(help="Training data from the simulated cell.", no_args_is_help=True)
StoreOutOpt = Annotated[Path, typer.Option(help="Zarr store to create or extend (resumes where it stopped).")]
StartSeedOpt = Annotated[int, typer.Option(help="First scene seed (training seeds are < 1,000,000).", min=0)]
CategoriesOpt = Annotated[str, typer.Option(help="Comma-separated garment categories, or 'all'.")]
HardFractionOpt = Annotated[float, typer.Option(help="Share of scenes crumpled hard (the rest easy).")]
WorkersOpt = Annotated[int, typer.Option(help="Worker processes on this machine.", min=1)]
RayAddressOpt = Annotated[Optional[str], typer.Option(
    help="Run the scenes on a Ray cluster ('auto', 'ray://head:10001'), or 'local' for a Ray instance started here "
         "with --workers CPUs.")]


def _categories(text: str) -> tuple[str, ...]:
    from mock_hardware.garments import CATEGORIES

    cats = CATEGORIES if text == "all" else tuple(c.strip() for c in text.split(","))
    unknown = [c for c in cats if c not in CATEGORIES]
    if unknown:
        raise typer.BadParameter(f"unknown categories {unknown}; choose from {', '.join(CATEGORIES)} or 'all'")
    return cats


def _progress_bar(scenes: int, what: str):
    """A bar of scenes done, with the labelled samples so far and their rate."""
    from tqdm import tqdm

    bar = tqdm(total=scenes, unit="scene", dynamic_ncols=True)

    def progress(n: int, samples: int, elapsed: float) -> None:
        bar.update(n)
        bar.set_postfix({what: samples, "per_s": f"{samples / max(elapsed, 1e-9):.2f}"})

    return bar, progress


@data_app.command("generate")
def data_generate(
    out: StoreOutOpt,
    scenes: Annotated[int, typer.Option(help="Number of crumpled scenes (seeds start-seed ...).", min=1)] = 100,
    start_seed: StartSeedOpt = 0,
    categories: CategoriesOpt = "long_sleeve",
    pulls_per_scene: Annotated[int, typer.Option(help="Random pulls tried from each crumpled scene.", min=1)] = 12,
    hard_fraction: HardFractionOpt = 0.7,
    outward_fraction: Annotated[float, typer.Option(help="Share of pulls aimed within --outward-spread-deg of outward (centroid to start) instead of uniformly; 0 is the paper's uniform sampling.")] = 0.0,
    outward_spread_deg: Annotated[float, typer.Option(help="Half-width of the outward (and target-aimed) pulls' direction range, degrees.")] = 60.0,
    flat_fraction: Annotated[float, typer.Option(help="Alignment data: share of scenes laid flat in a random pose (the rest not hard are easy).")] = 0.0,
    target_fraction: Annotated[float, typer.Option(help="Alignment data: share of pulls aimed within --outward-spread-deg of the target's centre.")] = 0.0,
    after_masks: Annotated[bool, typer.Option(help="Keep the garment mask after every pull (IoU labels for any target, later).")] = False,
    workers: WorkersOpt = 2,
    ray_address: RayAddressOpt = None,
    width: Annotated[int, typer.Option(help="Policy image width, px.", min=32)] = 128,
    height: Annotated[int, typer.Option(help="Policy image height, px.", min=32)] = 96,
    vertices: VerticesOpt = 400,
) -> None:
    """Generate labelled random pulls on crumpled garments (Zarr, appendable)."""

    from robot_app.datagen import GenerationConfig, generate

    cats = _categories(categories)
    config = GenerationConfig(
        categories=cats, hard_fraction=hard_fraction, pulls_per_scene=pulls_per_scene,
        vertices=vertices, image_width=width, image_height=height,
        outward_fraction=outward_fraction, outward_spread_deg=outward_spread_deg,
        flat_fraction=flat_fraction, target_fraction=target_fraction, after_masks=after_masks,
    )
    bar, progress = _progress_bar(scenes, "samples")
    with stops_cleanly(f"the scenes finished are in {out}; the same command resumes"):
        store = generate(out, range(start_seed, start_seed + scenes), config, workers=workers, progress=progress,
                         ray_address=ray_address)
    bar.close()
    typer.echo(f"{out}: {store.n_scenes} scenes, {store.n_samples} samples")


@data_app.command("expert")
def data_expert(
    out: StoreOutOpt,
    seeds: Annotated[int, typer.Option(help="Number of crumpled scenes (seeds start-seed ...).", min=1)] = 100,
    start_seed: StartSeedOpt = 0,
    categories: CategoriesOpt = "long_sleeve",
    oracle_fraction: Annotated[float, typer.Option(help="Share of scenes rolled out by the oracle (every state labelled); the rest by the action field (last state labelled).")] = 0.3,
    candidates: Annotated[int, typer.Option(help="Pulls tried and labelled at each labelled state (K).", min=1)] = 12,
    hard_fraction: HardFractionOpt = 0.7,
    flat_fraction: Annotated[float, typer.Option(help="Share of scenes laid flat in a random pose (the rest of those not hard are easy crumples).")] = 0.0,
    task: Annotated[str, typer.Option(help="smooth, or align: the alignment model and heuristic roll out and propose, the oracle keeps the pull best by IoU with the paper's target pose, rollouts run up to 35 steps.")] = "smooth",
    checkpoint: Annotated[Optional[Path], typer.Option(help="Action-field checkpoint that rolls out and proposes; default: the shipped one for the task.")] = None,
    workers: WorkersOpt = 1,
    ray_address: RayAddressOpt = None,
    vertices: VerticesOpt = 400,
    rank_by: Annotated[str, typer.Option(help="What the oracle's rollouts keep the best pull by: in_view (the coverage the camera sees, what a trial scores) or projected (the garment's projected area, as stores made before Dec 18).")] = "in_view",
    heights: Annotated[bool, typer.Option(help="Keep each state's height map above the table (from the depth image) beside its colour image.")] = False,
) -> None:
    """On-policy expert data: pulls labelled at the states the oracle and the action field reach."""

    from robot_app.expert_data import ExpertDataConfig, generate_expert
    from robot_app.oracle import OracleConfig

    cats = _categories(categories)
    per_source = max(candidates // 3, 1)  # a third from the network, a sixth from the heuristic, the rest uniform
    config = ExpertDataConfig(
        categories=cats, hard_fraction=hard_fraction, flat_fraction=flat_fraction, oracle_fraction=oracle_fraction,
        vertices=vertices, task=task,
        candidates=OracleConfig(candidates=candidates, from_action_field=per_source, from_heuristic=max(per_source // 2, 1)),
        checkpoint=str(checkpoint) if checkpoint else None, rank_by=rank_by, heights=heights,
    )
    bar, progress = _progress_bar(seeds, "pulls")
    with stops_cleanly(f"the seeds finished are in {out}; the same command resumes"):
        store = generate_expert(out, range(start_seed, start_seed + seeds), config, workers=workers,
                                progress=progress, ray_address=ray_address)
    bar.close()
    typer.echo(f"{out}: {store.n_scenes} labelled states, {store.n_samples} labelled pulls")


@data_app.command("summary")
def data_summary(
    store: Annotated[Path, typer.Argument(help="Zarr store written by `robot-app data generate` or `data expert`.")],
    first_scenes: Annotated[Optional[int], typer.Option(help="Only the store's first N scenes.")] = None,
) -> None:
    """Scenes, pulls and the distribution of their coverage gains, with the options the store was made with."""
    import numpy as np

    from policies.store import DataStore, label_summary

    opened = DataStore.open(store)
    s = label_summary(opened, first_scenes)
    flat = f", {s['flat_scenes']} flat" if s["flat_scenes"] else ""
    typer.echo(f"{store}: {s['scenes']} scenes ({s['hard_scenes']} hard{flat}), {s['pulls']} labelled pulls")
    for name, g in (("projected coverage gain", s),
                    ("in-view coverage gain", label_summary(opened, first_scenes, "view_coverage_delta")),
                    ("IoU gain with the paper's target", label_summary(opened, first_scenes, "iou_delta"))):
        if g["pulls"] and not np.isnan(g["mean"]):  # stores made before Dec 18 have no in-view label
            typer.echo(f"{name}: mean {g['mean']:+.4f}, sd {g['sd']:.4f}; {g['share_gain']:.0%} gain over 0.005, "
                       f"{g['share_loss']:.0%} lose over 0.005")
    samples = opened.read_samples()
    shown = samples["scene"] < s["scenes"]
    projected, in_view = samples["coverage_delta"][shown], samples["view_coverage_delta"][shown]
    if len(projected) > 2 and not np.isnan(in_view).any():
        typer.echo(f"in-view against projected gain: correlation {np.corrcoef(projected, in_view)[0, 1]:.3f}, "
                   f"mean difference {np.abs(projected - in_view).mean():.4f}")
    masks = opened.rows("scenes/mask", s["scenes"])
    if len(masks):  # where in-view and projected coverage part
        border = masks[:, 0].any(1) | masks[:, -1].any(1) | masks[:, :, 0].any(1) | masks[:, :, -1].any(1)
        typer.echo(f"states whose garment touches the image border: {border.mean():.0%}")
    if s["seeds"] != s["scenes"]:  # several labelled states a seed: say where they come from
        rollouts = ", ".join(f"{name} {n}" for name, n in s["rollouts"].items() if n)
        steps = ", ".join(str(n) for n in s["steps"])
        typer.echo(f"{s['seeds']} seeds; labelled states by rollout: {rollouts}; by actions before them (0, 1, ...): {steps}")
    generation = dict(opened.attrs).get("generation", {})
    typer.echo("made with: " + ", ".join(f"{k}={v}" for k, v in generation.items()))
