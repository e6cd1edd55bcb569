import json

import numpy as np
import pytest
from shapely.geometry import Polygon

from drivers.errors import GarmentError
from mock_hardware.garments import CATEGORIES, catalogue_outline, load_outline_file, validate_outline
from mock_hardware.mesh import GarmentMesh, mesh_outline, min_element_separation
from mock_hardware.physics import DEFAULT_PHYSICS, FLAT_CONTACT_SPARE
from mock_hardware.scene import SimCameraConfig


@pytest.mark.parametrize("category", CATEGORIES)
def test_catalogue_outline_is_a_simple_ccw_polygon_that_fits_the_view(category):
    outline = catalogue_outline(category)
    poly = Polygon(outline.polygon_m)
    assert poly.is_valid and poly.exterior.is_ccw
    assert 0.1 < outline.area_m2 < 0.4
    w, h = outline.extent_m
    view = SimCameraConfig().view_extent_m
    assert max(w, h) < view[0] and min(w, h) < view[1]
    assert np.allclose(poly.centroid.coords[0], 0.0, atol=1e-9)


def test_seeded_variation_is_reproducible_and_differs_between_seeds():
    a, b, c = catalogue_outline("tshirt", 5), catalogue_outline("tshirt", 5), catalogue_outline("tshirt", 6)
    assert np.array_equal(a.polygon_m, b.polygon_m)
    assert not np.allclose(a.polygon_m, c.polygon_m)
    nominal = catalogue_outline("tshirt").area_m2
    assert abs(a.area_m2 / nominal - 1) < 0.35


@pytest.mark.parametrize("category", CATEGORIES)
def test_mesh_has_default_vertex_count_and_preserves_area(category):
    outline = catalogue_outline(category)
    mesh = mesh_outline(outline)
    assert 300 <= len(mesh.vertices_m) <= 600
    assert mesh.area_m2 == pytest.approx(outline.area_m2, rel=1e-9)
    # An even mesh: no sliver triangles.
    v = mesh.vertices_m[mesh.triangles]
    angles = []
    for i in range(3):
        a, b, c = v[:, i], v[:, (i + 1) % 3], v[:, (i + 2) % 3]
        u, w = b - a, c - a
        cos = (u * w).sum(1) / np.linalg.norm(u, axis=1) / np.linalg.norm(w, axis=1)
        angles.append(np.degrees(np.arccos(np.clip(cos, -1, 1))))
    assert np.min(angles) > 20.0


@pytest.mark.parametrize("category", CATEGORIES)
def test_flat_mesh_keeps_elements_that_share_no_vertex_two_flex_radii_apart(category):
    # Closer, the flex's self-collision pushes the flat sheet apart at rest.
    for seed in (None, 0, 1, 2):
        gap = min_element_separation(mesh_outline(catalogue_outline(category, seed)))
        assert gap > 2 * FLAT_CONTACT_SPARE * DEFAULT_PHYSICS.flex_radius_m, (seed, gap)


def test_the_even_mesh_has_edges_of_one_length_and_keeps_elements_further_apart_than_area_bounds_did():
    outline = catalogue_outline("pants")
    mesh = mesh_outline(outline)
    lengths = np.linalg.norm(np.diff(mesh.vertices_m[mesh.edges], axis=1)[:, 0], axis=1)
    assert np.percentile(lengths, 95) / np.percentile(lengths, 5) < 2.0
    # Triangle's quality mesh with an area bound (the mesher of physics version 1) at the same count.
    import triangle

    n = len(outline.polygon_m)
    segments = np.stack([np.arange(n), (np.arange(n) + 1) % n], axis=1)
    quality = triangle.triangulate(
        {"vertices": outline.polygon_m, "segments": segments}, f"pq30a{outline.area_m2 / (2 * len(mesh.vertices_m)):.8f}"
    )
    old = GarmentMesh(np.asarray(quality["vertices"]), np.asarray(quality["triangles"]))
    assert min_element_separation(mesh) > 1.4 * min_element_separation(old)


def test_mesh_vertex_count_is_configurable():
    outline = catalogue_outline("towel")
    assert 130 <= len(mesh_outline(outline, 150).vertices_m) <= 170


def test_unknown_category_names_the_choices():
    with pytest.raises(GarmentError, match="tshirt"):
        catalogue_outline("sock")


def _write(tmp_path, content):
    path = tmp_path / "garment.json"
    path.write_text(content if isinstance(content, str) else json.dumps(content))
    return path


def test_user_outline_file_is_loaded_centred(tmp_path):
    path = _write(tmp_path, {"name": "square", "polygon_m": [[0, 0], [0.4, 0], [0.4, 0.4], [0, 0.4]]})
    outline = load_outline_file(path)
    assert outline.name == "square" and outline.category == "custom"
    assert outline.area_m2 == pytest.approx(0.16)
    assert np.allclose(outline.polygon_m.mean(axis=0), 0)


@pytest.mark.parametrize(
    "content, message",
    [
        ({"polygon_m": [[0, 0], [0.4, 0.4], [0.4, 0], [0, 0.4]]}, "not a simple closed polygon"),
        ({"polygon_m": [[0, 0], [0.4, 0]]}, "at least 3"),
        ({"polygon_m": [[0, 0], [0.05, 0], [0.05, 0.05], [0, 0.05]]}, "below 0.01"),
        ({"polygon_m": [[0, 0], [3, 0], [3, 2], [0, 2]]}, "larger than the table"),
        ({"outline": [[0, 0]]}, "polygon_m"),
        ({"polygon_m": [["a", "b"], [1, 2], [3]]}, "number pairs"),
        ("{not json", "not valid JSON"),
    ],
)
def test_bad_outline_files_are_refused_with_the_reason(tmp_path, content, message):
    path = _write(tmp_path, content)
    with pytest.raises(GarmentError, match=message):
        load_outline_file(path, max_extent_m=SimCameraConfig().view_extent_m)


def test_missing_outline_file(tmp_path):
    with pytest.raises(GarmentError, match="does not exist"):
        load_outline_file(tmp_path / "nope.json")


def test_clockwise_and_explicitly_closed_rings_are_normalised():
    ring = np.array([[0, 0], [0, 0.4], [0.4, 0.4], [0.4, 0], [0, 0]], dtype=float)
    outline = validate_outline(ring)
    assert len(outline.polygon_m) == 4
    assert Polygon(outline.polygon_m).exterior.is_ccw
