import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import pytest  # noqa: E402

from mock_hardware.cell import SimCell  # noqa: E402
from mock_hardware.crumple import crumple  # noqa: E402
from mock_hardware.garments import catalogue_outline  # noqa: E402


@pytest.fixture(scope="session")
def hard_tshirt_snapshots():
    """A tshirt cell and snapshots of three hard crumpled states (seeds 1-3)."""
    cell = SimCell(catalogue_outline("tshirt"))
    snaps = []
    for seed in (1, 2, 3):
        crumple(cell, "hard", seed)
        snaps.append(cell.snapshot())
    return cell, snaps
