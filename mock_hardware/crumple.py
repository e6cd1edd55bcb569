"""Crumpled initial states, made the way the peers make them.

hard: grasp one random point, lift it until the garment hangs free, swing
      it sideways, drop it, let it settle (FlingBot / Cloth Funnels).
easy: a few small lifts and displacements of random points, released.
Both end with a random yaw and a placement inside the camera's view.
"""

from __future__ import annotations

from enum import Enum

import numpy as np

from mock_hardware.cell import SimCell
from mock_hardware.refine import run_refined

DIFFICULTIES = ("hard", "easy", "flat")

# A drop that balls the garment tighter than this is dropped again: such a
# pile (1000+ self-contacts) never comes to rest in the contact solver and
# creeps across the table by itself; the peers' hard states lie above it.
MIN_HARD_COVERAGE = 0.25
HARD_ATTEMPTS = 3


class Difficulty(str, Enum):
    hard = "hard"
    easy = "easy"
    flat = "flat"


def crumple(cell: SimCell, difficulty: str, seed: int) -> None:
    """Put the cell's garment into a seeded crumpled state (deterministic).

    One that leaves layers through each other or cloth in the table, or
    blows up, is made again at finer timesteps (mock_hardware/refine.py).
    """
    if difficulty not in DIFFICULTIES:
        raise ValueError(f"unknown difficulty {difficulty!r}; choose one of {', '.join(DIFFICULTIES)}")
    run_refined(cell, lambda: _crumple_once(cell, difficulty, seed), crossings_allowed=0)


def _crumple_once(cell: SimCell, difficulty: str, seed: int) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(HARD_ATTEMPTS if difficulty == "hard" else 1):
        cell.reset()
        if difficulty == "hard":
            _drop_from_height(cell, rng)
            if cell.coverage() < MIN_HARD_COVERAGE:
                continue  # the next attempt draws a new grasp point and lift from the same stream
        elif difficulty == "easy":
            _small_displacements(cell, rng)
        break
    _place_in_view(cell, rng)
    # Settle fully: a pile still creeping outwards would credit the next
    # pull with coverage it did not make.
    cell.settle(max_time_s=3.0, speed_tol_m_s=0.005)


def _drop_from_height(cell: SimCell, rng: np.random.Generator) -> None:
    vertex = int(rng.integers(len(cell.vertices)))
    start = cell.vertices[vertex].copy()
    # High enough that the garment hangs clear of the table (its longest
    # extent), plus a random margin as in the peers' 0.5-1.6 m lifts.
    span = max(cell.outline.extent_m)
    lift = span * rng.uniform(0.5, 1.0) + 0.05
    cell.grasp(vertex)
    cell.move_grasp(start + np.array([0.0, 0.0, lift]), speed_m_s=1.0)
    # Move sideways while lowering part way, laying some of the garment
    # out on the table before the drop, as a hand would.
    angle = rng.uniform(0, 2 * np.pi)
    reach = rng.uniform(0.05, 0.3)
    side = start + np.array([reach * np.cos(angle), reach * np.sin(angle), lift * rng.uniform(0.5, 1.0)])
    cell.move_grasp(side, speed_m_s=0.5)
    cell.release()
    cell.settle(max_time_s=1.5)


def _small_displacements(cell: SimCell, rng: np.random.Generator) -> None:
    for _ in range(int(rng.integers(3, 5))):
        vertex = int(rng.integers(len(cell.vertices)))
        start = cell.vertices[vertex].copy()
        cell.grasp(vertex)
        lift = rng.uniform(0.05, 0.2)
        angle = rng.uniform(0, 2 * np.pi)
        reach = rng.uniform(0.12, 0.3)
        shift = reach * np.array([np.cos(angle), np.sin(angle), 0.0])
        cell.move_grasp(start + np.array([0.0, 0.0, lift]), speed_m_s=0.8)
        cell.move_grasp(start + shift + np.array([0.0, 0.0, lift * 0.5]), speed_m_s=0.8)
        cell.release()
        cell.settle(max_time_s=0.6)


def _place_in_view(cell: SimCell, rng: np.random.Generator) -> None:
    """Random yaw, then a translation that keeps every vertex in view."""
    cell.place_garment(np.zeros(2), rng.uniform(-np.pi, np.pi))
    xy = cell.vertices[:, :2]
    margin = 0.03
    half = np.array(cell.camera.view_extent_m) / 2 - margin
    lo = -half - xy.min(axis=0)
    hi = half - xy.max(axis=0)
    offset = np.where(lo < hi, rng.uniform(np.minimum(lo, hi), np.maximum(lo, hi)), 0.0)
    # A garment wider than the view is centred on that axis.
    cell.place_garment(offset, 0.0)
