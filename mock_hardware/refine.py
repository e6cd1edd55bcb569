"""Run a motion of the cell again, at a finer timestep, when it ended unphysically.

The cell steps at ``CellPhysics.timestep_s`` (6 ms). There, now and then,
a press squeezing two layers between the tip and the table pushes one
through the other or into the table, or a press into a tall pile blows
the contact solver up; at 3 ms this was rare and at 1.5 ms rarer still,
but a step costs the same at any size, so running everything at 3 ms
would double the cost of a sample. Cloth cannot pass through itself or
the table, so a motion that ends so has shown its own integration error:
it is put back and run again from where it began at the next finer step
of ``CellPhysics.fine_timesteps_s``. The finest step's outcome stands,
whatever it is.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

from mock_hardware.cell import SimCell, SimulationError

T = TypeVar("T")


def run_refined(cell: SimCell, motion: Callable[[], T], crossings_allowed: int | None = None) -> T:
    """``motion()``, run again at finer timesteps while it diverges or ends unphysically.

    Unphysical: more layer crossings than ``crossings_allowed`` (default: as
    many as the garment has now), or a vertex sunk into the table. Divergence
    at the finest step raises ``SimulationError``.
    """
    result = _run_refined(cell, motion, crossings_allowed)
    # After mj_step the positions the camera and the coverage read are those of the last step's start; a restored
    # snapshot's are its own. Recompute them, so that whatever looks next sees the state a snapshot would keep.
    cell.forward()
    return result


def _run_refined(cell: SimCell, motion: Callable[[], T], crossings_allowed: int | None) -> T:
    finer = [dt for dt in cell.physics.fine_timesteps_s if dt < cell.dt]
    if not finer:
        return motion()
    allowed = cell.layer_crossings() if crossings_allowed is None else crossings_allowed
    before = cell.snapshot()
    *tries, finest = [cell.dt, *finer]
    for dt in tries:
        with cell.timestep(dt):
            try:
                result = motion()
                if cell.layer_crossings() <= allowed and not cell.sunk_into_table():
                    return result
            except SimulationError:
                pass
        cell.restore(before)
        cell.fine_reruns += 1
    with cell.timestep(finest):
        return motion()  # the finest step's outcome stands
