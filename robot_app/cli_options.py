"""Options and checks that several commands share."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

GarmentOpt = Annotated[str, typer.Option(help="Catalogue category: tshirt, long_sleeve, pants, skirt, dress, jumpsuit, towel.")]
GarmentFileOpt = Annotated[
    Optional[Path], typer.Option(help='Your own outline: JSON {"name": ..., "polygon_m": [[x, y], ...]} in metres.')
]
def _difficulty(value: str) -> str:
    from mock_hardware.crumple import DIFFICULTIES

    if value not in DIFFICULTIES:
        raise typer.BadParameter(f"{value!r} is not a difficulty; choose one of {', '.join(DIFFICULTIES)}")
    return value


# The mesh of the simulated garment; the cell is tuned at 400 vertices, and memory and time grow fast beyond 2,000.
VERTEX_RANGE = (30, 2000)


def _vertices(value: int) -> int:
    lo, hi = VERTEX_RANGE
    if not lo <= value <= hi:
        raise typer.BadParameter(f"{value} vertices is outside [{lo}, {hi}]: fewer cannot make a garment's shape, more "
                                 "takes memory and minutes a pull (the cell is tuned at 400)")
    return value


DifficultyOpt = Annotated[str, typer.Option(help="Initial state: hard, easy or flat.", callback=_difficulty)]
SeedOpt = Annotated[int, typer.Option(help="Seed of the garment's size and its crumpled state.")]
VerticesOpt = Annotated[int, typer.Option(help="Target vertex count of the garment mesh (30 to 2,000).", callback=_vertices)]


def _cell(garment: str, garment_file: Path | None, difficulty: str, seed: int, vertices: int, random_appearance: bool):
    from robot_app.sim_setup import make_sim_cell

    return make_sim_cell(garment, garment_file, difficulty, seed, vertices, random_appearance)


def say_if_trained_for_another_task(checkpoint: Path | None, task: str) -> None:
    """A note on stderr when a checkpoint the user named was trained for the other task (run-trial, eval)."""
    if checkpoint is None:
        return
    from policies.checkpoint import task_mismatch_note

    if note := task_mismatch_note(checkpoint, task):
        typer.echo(note, err=True)
