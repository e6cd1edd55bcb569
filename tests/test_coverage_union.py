"""mock_hardware/coverage.py: the projected area survives a union the floating-point overlay cannot do."""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np
import pytest
import shapely
from shapely.errors import GEOSException

from mock_hardware import coverage
from mock_hardware.cell import SimCell
from mock_hardware.garments import catalogue_outline


def _folded_mesh() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A flat tshirt's vertices, the same with the right half folded over the left (layers that overlap), and
    the triangles."""
    cell = SimCell(catalogue_outline("tshirt"))
    flat = cell.vertices[:, :2].copy()
    folded = flat.copy()
    centre = np.median(flat[:, 0])
    right = flat[:, 0] > centre
    folded[right, 0] = 2 * centre - flat[right, 0]
    return flat, folded, cell._triangles


def test_a_failed_exact_union_falls_back_to_the_snapped_one_and_keeps_the_area(monkeypatch, caplog):
    flat, xy, triangles = _folded_mesh()
    exact = coverage.projected_area_m2(xy, triangles)
    real_union = shapely.union_all

    def union_that_fails_unless_snapped(polygons, grid_size=None, **kwargs):
        if grid_size is None:
            raise GEOSException("TopologyException: found non-noded intersection between LINESTRING (...)")
        return real_union(polygons, grid_size=grid_size, **kwargs)

    monkeypatch.setattr(coverage.shapely, "union_all", union_that_fails_unless_snapped)
    with caplog.at_level(logging.WARNING, logger="mock_hardware.coverage"):
        snapped = coverage.projected_area_m2(xy, triangles)
    assert snapped == pytest.approx(exact, rel=1e-5)
    assert "exact union failed" in caplog.text
    # The fold counts its two layers once: about half of the flat garment's area is left.
    assert 0.4 < exact / coverage.projected_area_m2(flat, triangles) < 0.75


def test_the_fold_that_stopped_the_expert_generator_gets_its_area():
    # The projected mesh of expert seed 4,741 (round 2) at the pull whose exact union raised "found non-noded
    # intersection" and ended the generator; saved in float64 as the cell held it.
    fold = np.load(Path(__file__).parent / "fixtures" / "geos_non_noded_fold.npz")
    xy, triangles = fold["vertices_xy"], fold["triangles"]
    area = coverage.projected_area_m2(xy, triangles)
    # Against a 0.25 mm raster of the same triangles (a raster over-counts along the outline).
    step = 2.5e-4
    origin = xy.min(axis=0) - 4 * step
    size = np.ceil((xy.max(axis=0) - origin) / step).astype(int) + 8
    raster = np.zeros((size[1], size[0]), np.uint8)
    for triangle in np.round((xy[triangles] - origin) / step).astype(np.int32):
        cv2.fillPoly(raster, [triangle], 1)  # one at a time: fillPoly fills several polygons even-odd
    assert area == pytest.approx(raster.sum() * step**2, rel=0.01)
