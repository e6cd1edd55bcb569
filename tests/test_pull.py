import numpy as np
import pytest

from bench.sim import random_pull_on_garment
from mock_hardware.cell import SimCell, SimulationError
from mock_hardware.garments import catalogue_outline
from mock_hardware.intersections import hop_distances, layer_crossings
from mock_hardware.pull import SimPullConfig, sim_pull


def _edge_pulls(cell, rng, n, outward=True):
    """Start near the garment's outer edge, pull away from (or towards) its centre."""
    verts = cell.vertices
    centre = verts[:, :2].mean(axis=0)
    radial = np.linalg.norm(verts[:, :2] - centre, axis=1)
    far = np.argsort(-radial)[:40]
    for index in rng.choice(far, n, replace=False):
        out = verts[index, :2] - centre
        out /= np.linalg.norm(out)
        start = verts[index, :2] - 0.03 * out
        theta = float(np.arctan2(out[1], out[0])) + (0.0 if outward else np.pi)
        yield start, theta


def test_outward_edge_pulls_raise_coverage_on_average(hard_tshirt_snapshots):
    cell, snaps = hard_tshirt_snapshots
    rng = np.random.default_rng(0)
    gains, blown_up = [], 0
    for snap in snaps:
        cell.restore(snap)
        pulls = list(_edge_pulls(cell, rng, 3))
        for start, theta in pulls:
            cell.restore(snap)
            before = cell.coverage()
            try:
                result = sim_pull(cell, start, theta, 0.15)
            except SimulationError:
                blown_up += 1  # a blow-up at every step (mock_hardware/refine.py)
                continue
            assert result.contact_made
            gains.append(cell.coverage() - before)
    assert blown_up == 0 and len(gains) == 9
    # Measured +0.031 over these 9 pulls, every one a gain (physics version 3);
    # a pull that dragged the pile whole would average about zero.
    assert np.mean(gains) > 0.005


def test_inward_pull_on_a_flat_garment_lowers_coverage():
    cell = SimCell(catalogue_outline("towel"))
    cell.settle(0.2)
    rng = np.random.default_rng(1)
    losses, blown_up = [], 0
    snap = cell.snapshot()
    for start, theta in _edge_pulls(cell, rng, 4, outward=False):
        cell.restore(snap)
        try:
            sim_pull(cell, start, theta, 0.15)
        except SimulationError:  # the tip pinching the sheet to the table at every step
            blown_up += 1
            continue
        losses.append(cell.coverage() - 1.0)
    assert blown_up == 0 and len(losses) == 4
    assert np.mean(losses) < -0.02


def test_pull_reports_contact_force_profile_and_distance(hard_tshirt_snapshots):
    cell, snaps = hard_tshirt_snapshots
    cell.restore(snaps[1])
    start, theta = next(_edge_pulls(cell, np.random.default_rng(2), 1))
    config = SimPullConfig(press_force_n=3.0, hard_force_limit_n=40.0)
    result = sim_pull(cell, start, theta, 0.12, config)
    assert result.contact_made and result.completed and result.stop_reason == ""
    assert result.distance_slid_m == pytest.approx(0.12, abs=0.02)
    assert len(result.time_s) == len(result.force_n) == len(result.tcp_xyz) > 10
    assert result.max_force_n < config.hard_force_limit_n
    # The tip ends the pull out of the camera's view.
    assert abs(cell.tip_xyz[1]) > cell.camera.view_extent_m[1] / 2


def test_pull_stops_on_the_hard_force_limit(hard_tshirt_snapshots):
    cell, snaps = hard_tshirt_snapshots
    cell.restore(snaps[0])
    start, theta = next(_edge_pulls(cell, np.random.default_rng(3), 1))
    result = sim_pull(cell, start, theta, 0.15, SimPullConfig(press_force_n=3.0, hard_force_limit_n=3.5))
    assert not result.completed
    assert "hard limit" in result.stop_reason
    assert not cell.in_force_mode


def test_pull_beside_the_garment_presses_the_table():
    cell = SimCell(catalogue_outline("towel"))
    result = sim_pull(cell, np.array([0.55, 0.4]), 0.0, 0.05, settle=False)
    assert result.contact_made  # the table itself stops the tip
    assert cell.coverage() == pytest.approx(1.0, abs=0.01)


# 200 random pulls in four chunks of 50, so that `pytest -n 2` runs them side by side.
_CHUNKS, _PULLS_PER_CHUNK = 4, 50


@pytest.mark.slow
@pytest.mark.parametrize("chunk", range(_CHUNKS))
def test_200_random_pulls_stay_finite_and_above_the_table(hard_tshirt_snapshots, chunk):
    """No NaN, no blow-up, no cloth pressed into the table, no layer pushed through another.

    A pull that ends so at the 6 ms step is run again at 3 ms and then
    1.5 ms (mock_hardware/refine.py); what is counted here is the outcome
    that stands. A blow-up at every step raises SimulationError, and the
    state is restored as the mock arm does. A layer through another is an
    edge of the mesh piercing a triangle three or more edges away
    (mock_hardware/intersections.py).
    """
    cell, snaps = hard_tshirt_snapshots
    hops = hop_distances(cell.triangles, len(cell.vertices))
    rng = np.random.default_rng([11, chunk])
    blown_up = sunk = crossed = 0
    reruns = cell.fine_reruns
    for i in range(_PULLS_PER_CHUNK):
        if i % 20 == 0:  # a fresh crumpled state every 20 pulls, the chunks starting on different ones
            cell.restore(snaps[(chunk + i // 20) % len(snaps)])
            layers = layer_crossings(cell.vertices, cell.triangles, hops)
            assert layers == 0  # the crumple left no layer through another
        start, theta, dist = random_pull_on_garment(cell, rng)
        before = cell.snapshot()
        try:
            sim_pull(cell, start, theta, dist)
        except SimulationError:
            blown_up += 1
            cell.restore(before)
        verts = cell.vertices
        assert np.all(np.isfinite(verts))
        assert verts[:, 2].min() > -0.03  # never through: a sunk vertex is still held by the table
        sunk += int(verts[:, 2].min() < -0.005)
        layers_before, layers = layers, layer_crossings(verts, cell.triangles, hops)
        crossed += int(layers > layers_before)
        assert verts[:, 2].max() < 0.3
        assert 0.1 < cell.coverage() < 1.05
    print(f"blow-ups detected: {blown_up}, vertices pressed into the table: {sunk}, "
          f"pulls that pushed a layer through another: {crossed}, of {_PULLS_PER_CHUNK}; "
          f"runs again at a finer step: {cell.fine_reruns - reruns}")
    # Before the reruns (physics version 2) the chunks had 3, 0, 1, 0 blow-ups and 1, 0, 2, 5 crossing pulls.
    assert blown_up == 0
    assert sunk == 0
    assert crossed == 0


def test_the_mock_arm_cuts_a_slide_at_the_workspace_edge_as_the_ur_driver_does():
    from drivers.errors import SafetyError
    from drivers.types import PullCommand
    from mock_hardware.drivers import MockArm

    cell = SimCell(catalogue_outline("towel"))
    arm = MockArm(cell)
    hx = arm.workspace.hi[0]
    # From 0.10 m inside the edge, 0.30 m outwards: executed, cut to 0.10 m.
    start = np.array([hx - 0.10, 0.0, 0.0])
    result = arm.pull(PullCommand(start, np.array([1.0, 0.0, 0.0]), 0.30, 3.0))
    assert "shortened from 0.300 m to 0.100 m" in result.stop_reason
    assert 0.0 < result.distance_slid_m <= 0.10 + 1e-3
    assert result.tcp_xyz[:, 0].max() <= hx + 0.01  # the tip never left the workspace
    # Too little left to be worth a pull (under min_slide_m): refused before any motion.
    with pytest.raises(SafetyError, match="end .* outside the workspace"):
        arm.pull(PullCommand(np.array([hx - 0.01, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]), 0.30, 3.0))
    # With shortening off, the long slide is refused as well.
    strict = MockArm(cell, shorten_to_workspace=False)
    with pytest.raises(SafetyError, match="end .* outside the workspace"):
        strict.pull(PullCommand(start, np.array([1.0, 0.0, 0.0]), 0.30, 3.0))
