"""A motion that ends unphysically is run again, from where it began, at a finer timestep."""

import numpy as np
import pytest

from mock_hardware.cell import SimCell, SimulationError
from mock_hardware.garments import catalogue_outline
from mock_hardware.refine import run_refined


@pytest.fixture(scope="module")
def towel() -> SimCell:
    return SimCell(catalogue_outline("towel"))


def _folded_through_itself(vertices: np.ndarray) -> np.ndarray:
    """The right half folded over the left, its far end pushed down through the left half."""
    out = vertices.copy()
    right = out[:, 0] > 0
    away = out[right, 0] / out[right, 0].max()
    out[right, 0] = -out[right, 0]
    out[right, 2] = 0.02 * (1 - away)  # 2 cm up at the fold, down on the table at the far end
    return out


def _recording(cell: SimCell, at_coarse_step, seen: list[float]):
    """A motion that does ``at_coarse_step()`` at the cell's 6 ms step and a few quiet steps otherwise."""

    def motion() -> float:
        seen.append(cell.dt)
        if cell.dt > 0.004:
            at_coarse_step()
        else:
            cell.step(3)
        return cell.dt

    return motion


def test_a_motion_that_passes_the_cloth_through_itself_is_run_again_at_the_fine_step(towel):
    towel.reset()
    flat = towel.vertices.copy()
    towel._set_vertex_positions(_folded_through_itself(flat))
    assert towel.layer_crossings() > 10  # the fold is through the sheet
    towel.reset()
    seen: list[float] = []
    reruns = towel.fine_reruns
    result = run_refined(towel, _recording(towel, lambda: towel._set_vertex_positions(_folded_through_itself(flat)), seen))
    assert seen == [0.006, 0.003] and result == 0.003  # the fine run's outcome stands
    assert towel.fine_reruns == reruns + 1
    assert towel.dt == 0.006  # back at the coarse step afterwards
    assert towel.layer_crossings() == 0
    assert np.abs(towel.vertices - flat).max() < 0.002  # run from where it began: the flat towel


def test_a_motion_that_sinks_cloth_into_the_table_or_diverges_is_run_again(towel):
    towel.reset()
    sunk = towel.vertices.copy()
    sunk[0, 2] = -0.01

    seen: list[float] = []
    run_refined(towel, _recording(towel, lambda: towel._set_vertex_positions(sunk), seen))
    assert seen == [0.006, 0.003] and not towel.sunk_into_table()

    def diverge() -> None:
        raise SimulationError("blew up")

    seen = []
    run_refined(towel, _recording(towel, diverge, seen))
    assert seen == [0.006, 0.003]


def test_a_clean_motion_runs_once_and_divergence_at_every_step_is_raised(towel):
    towel.reset()
    seen: list[float] = []
    reruns = towel.fine_reruns
    run_refined(towel, _recording(towel, lambda: towel.step(3), seen))
    assert seen == [0.006] and towel.fine_reruns == reruns

    def always_diverges() -> None:
        seen.append(towel.dt)
        raise SimulationError("blew up")

    seen = []
    with pytest.raises(SimulationError):
        run_refined(towel, always_diverges)
    assert seen == [0.006, 0.003, 0.0015]  # every step of CellPhysics.fine_timesteps_s tried
    assert towel.dt == 0.006


def test_a_cell_already_at_the_finest_step_runs_the_motion_once(towel):
    towel.reset()
    seen: list[float] = []
    with towel.timestep(0.0015):
        run_refined(towel, _recording(towel, lambda: None, seen))
    assert seen == [0.0015]
