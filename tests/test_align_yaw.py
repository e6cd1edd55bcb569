"""bench/align_yaw.py: the garment's yaw error against the target, and the flat outline's IoU turned."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from bench.align_yaw import flat_iou_turned, garment_yaw_deg, wrap_deg, yaw_error_deg
from mock_hardware.garments import catalogue_outline


def _turned(points: np.ndarray, deg: float) -> np.ndarray:
    a = np.radians(deg)
    return points @ np.array([[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]])


def test_the_yaw_of_a_turned_moved_and_jittered_cloth_is_the_turn():
    rest = np.random.default_rng(0).uniform(-0.3, 0.3, (200, 2)) * [1.0, 1.6]
    jitter = np.random.default_rng(1).normal(0, 0.005, rest.shape)
    for deg in (0.0, 37.0, -120.0, 179.0):
        got = garment_yaw_deg(rest, _turned(rest, deg) + [0.2, -0.1] + jitter)
        assert abs(wrap_deg(got - deg)) < 1.0
    # A cloth turned face down (mirrored) is given the proper rotation nearest to it, never a reflection.
    mirrored = rest * [-1.0, 1.0]
    assert np.isfinite(garment_yaw_deg(rest, mirrored))


def test_the_error_is_measured_from_the_targets_neck_direction():
    rest = np.array([[0.0, 0.3], [-0.2, 0.0], [0.2, 0.0], [0.0, -0.3]])  # neck at +y in the garment frame
    cell = SimpleNamespace(mesh=SimpleNamespace(vertices_m=rest), vertices=np.c_[_turned(rest, -90.0), np.zeros(4)])
    assert yaw_error_deg(cell) == pytest.approx(0.0, abs=1e-6)  # neck at +x: the paper's target
    cell.vertices = np.c_[_turned(rest, 90.0), np.zeros(4)]  # neck at -x: the wrong way round
    assert abs(yaw_error_deg(cell)) == pytest.approx(180.0, abs=1e-6)
    assert yaw_error_deg(cell, target_yaw_deg=180.0) == pytest.approx(0.0, abs=1e-6)


def test_a_flat_outline_turned_overlaps_itself_less_than_once_and_fully_at_no_turn():
    polygon = catalogue_outline("long_sleeve", seed=1_000_000).polygon_m
    assert flat_iou_turned(polygon, 0.0) == pytest.approx(1.0)
    assert flat_iou_turned(polygon, 360.0) == pytest.approx(1.0, abs=0.01)
    quarter = flat_iou_turned(polygon, 90.0)
    assert 0.2 < quarter < 0.8 and flat_iou_turned(polygon, -90.0) == pytest.approx(quarter, abs=0.02)
    assert flat_iou_turned(polygon, 10.0) > flat_iou_turned(polygon, 30.0)
