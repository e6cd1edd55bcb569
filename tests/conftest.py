import os
import pickle
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import pytest  # noqa: E402

from mock_hardware.cell import SimCell  # noqa: E402
from mock_hardware.crumple import crumple  # noqa: E402
from mock_hardware.garments import catalogue_outline  # noqa: E402


def _crumpled(cell: SimCell) -> list:
    snaps = []
    for seed in (1, 2, 3):
        crumple(cell, "hard", seed)
        snaps.append(cell.snapshot())
    return snaps


@pytest.fixture(scope="session")
def hard_tshirt_snapshots(tmp_path_factory):
    """A tshirt cell and snapshots of three hard crumpled states (seeds 1-3).

    Under `pytest -n 2` the first worker to get here crumples and leaves the
    snapshots for the other (a seeded crumple is the same in every process).
    """
    cell = SimCell(catalogue_outline("tshirt"))
    if "PYTEST_XDIST_WORKER" not in os.environ:
        return cell, _crumpled(cell)
    from filelock import FileLock

    shared = tmp_path_factory.getbasetemp().parent / "hard_tshirt_snapshots.pkl"
    with FileLock(f"{shared}.lock"):
        if shared.exists():
            snaps = pickle.loads(shared.read_bytes())
            cell.restore(snaps[-1])  # where crumpling would have left the cell
        else:
            snaps = _crumpled(cell)
            shared.write_bytes(pickle.dumps(snaps))
    return cell, snaps
