import numpy as np
import pytest

from mock_hardware.cell import SimCell
from mock_hardware.crumple import crumple
from mock_hardware.garments import catalogue_outline
from mock_hardware.render import CellRenderer
from mock_hardware.scene import Appearance
from trials.coverage import mask_coverage


def test_flat_garment_has_full_coverage_and_rests_on_the_table():
    cell = SimCell(catalogue_outline("towel"))
    cell.settle(0.3)
    assert cell.coverage() == pytest.approx(1.0, abs=0.005)
    z = cell.vertices[:, 2]
    assert np.all(z > 0) and np.all(z < 0.01)


def test_image_coverage_agrees_with_state_coverage(hard_tshirt_snapshots):
    cell, snaps = hard_tshirt_snapshots
    with CellRenderer(cell) as renderer:
        cell.reset()
        cases = [cell.snapshot(), *snaps]
        for snap in cases:
            cell.restore(snap)
            frame = renderer.frame()
            mask = renderer.garment_mask()
            image = mask_coverage(mask, cell.flat_area_m2, frame.depth_m, frame.intrinsics)
            assert image == pytest.approx(cell.coverage(), abs=0.02)


def test_render_shapes_units_and_mask_agree():
    cell = SimCell(catalogue_outline("skirt"), appearance=Appearance.random(4))
    with CellRenderer(cell) as renderer:
        frame = renderer.frame()
        mask = renderer.garment_mask()
    h, w = cell.camera.height, cell.camera.width
    assert frame.rgb.shape == (h, w, 3) and frame.rgb.dtype == np.uint8
    assert frame.depth_m.dtype == np.float32
    # The bare table is the camera height away; the flat garment one collision thickness closer.
    assert np.median(frame.depth_m[~mask]) == pytest.approx(cell.camera.height_m, abs=1e-3)
    assert 0 < cell.camera.height_m - np.median(frame.depth_m[mask]) < 2 * cell.physics.flex_radius_m + 0.002
    # The garment's colour differs from the table's where the mask says so.
    assert np.abs(frame.rgb[mask].mean(0) - frame.rgb[~mask].mean(0)).max() > 20


def test_seeded_crumple_is_reproducible_and_seeds_differ():
    cell = SimCell(catalogue_outline("towel"), target_vertices=200)  # coarse: quicker, as reproducible
    crumple(cell, "easy", 7)
    first = cell.vertices.copy()
    crumple(cell, "easy", 7)
    assert np.array_equal(first, cell.vertices)
    crumple(cell, "easy", 8)
    assert not np.allclose(first, cell.vertices)


def test_snapshot_restore_replays_exactly(hard_tshirt_snapshots):
    cell, snaps = hard_tshirt_snapshots
    cell.restore(snaps[0])
    cell.step(50)
    after_a = cell.vertices.copy()
    cell.restore(snaps[0])
    cell.step(50)
    assert np.array_equal(after_a, cell.vertices)


def test_crumpled_states_stay_in_view_and_hard_is_more_crumpled_than_easy(hard_tshirt_snapshots):
    cell, snaps = hard_tshirt_snapshots
    view = np.array(cell.camera.view_extent_m) / 2
    hard = []
    for snap in snaps:
        cell.restore(snap)
        hard.append(cell.coverage())
        assert np.all(np.abs(cell.vertices[:, :2]) < view)
    easy = []
    for seed in (1, 2, 3):
        crumple(cell, "easy", seed)
        easy.append(cell.coverage())
    assert max(hard) < 0.8 and min(easy) > 0.55
    assert np.mean(hard) < np.mean(easy)


def test_no_vertex_sinks_far_into_the_table(hard_tshirt_snapshots):
    # Known softness: MuJoCo's contacts scale with the 0.1 g vertex mass, so
    # a vertex under a pile sits a few mm into the table (-5.5 mm measured).
    cell, snaps = hard_tshirt_snapshots
    for snap in snaps:
        cell.restore(snap)
        assert cell.vertices[:, 2].min() > -0.01


def test_a_restored_state_moves_as_the_live_one():
    # The solver's warm start is part of the state: without it a restored cloth leaves the live one's path
    # within a pull, and an evaluation (which restores each scene) and a trial of the same seed differ.
    live, restored = (SimCell(catalogue_outline("towel"), target_vertices=200) for _ in range(2))
    for cell in (live, restored):
        crumple(cell, "easy", 7)
    restored.restore(restored.snapshot())
    assert np.array_equal(live.vertices, restored.vertices)  # what a camera sees of each
    for cell in (live, restored):
        cell.set_tip_target(cell.tip_xyz + np.array([0.0, 0.0, -0.05]))
        cell.step(100)
    assert np.array_equal(live.vertices, restored.vertices)
