import json

import numpy as np
import pytest
from shapely.geometry import Polygon

from drivers.errors import GarmentError
from mock_hardware.garments import CATEGORIES, catalogue_outline, load_outline_file, validate_outline
from mock_hardware.mesh import mesh_outline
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
    # Triangle's quality switch: no angle under 30 degrees (allow a little slack).
    v = mesh.vertices_m[mesh.triangles]
    angles = []
    for i in range(3):
        a, b, c = v[:, i], v[:, (i + 1) % 3], v[:, (i + 2) % 3]
        u, w = b - a, c - a
        cos = (u * w).sum(1) / np.linalg.norm(u, axis=1) / np.linalg.norm(w, axis=1)
        angles.append(np.degrees(np.arccos(np.clip(cos, -1, 1))))
    assert np.min(angles) > 20.0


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
