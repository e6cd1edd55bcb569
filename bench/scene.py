"""A fresh hard crumple for the benchmarks that try pulls on it: the cell, its camera, the first frame."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from calibration.table_mapping import TableMapper
from drivers.types import Frame
from mock_hardware.cell import SimCell
from mock_hardware.drivers import MockCamera
from mock_hardware.physics import DEFAULT_PHYSICS, CellPhysics
from robot_app.oracle import Objective, OracleArm, PullTrier
from robot_app.sim_setup import make_sim_cell


@dataclass
class FreshScene:
    cell: SimCell
    camera: MockCamera
    frame: Frame
    mask: np.ndarray  # the simulator's garment mask of the first frame

    def trier(self, objective: Objective | None = None, press_force_n: float = 3.0) -> PullTrier:
        """Tries pulls from the cell's state and puts it back (ranked by ``objective``; None: coverage)."""
        mapper = TableMapper(self.camera.intrinsics, self.camera.T_base_camera)
        return PullTrier(self.cell, OracleArm(self.cell), mapper, press_force_n, objective)


@contextmanager
def fresh_crumple(seed: int, garment: str = "long_sleeve", physics: CellPhysics = DEFAULT_PHYSICS
                  ) -> Iterator[FreshScene]:
    """The hard crumple of ``seed``; raises SimulationError if it diverged. The camera is closed after."""
    cell = make_sim_cell(garment, None, "hard", seed, physics=physics)
    camera = MockCamera(cell)
    try:
        yield FreshScene(cell, camera, camera.capture(), camera.ground_truth_mask())
    finally:
        camera.disconnect()
