"""Garment outlines: a parametric catalogue in metres, and users' own files.

Every outline is a closed, counter-clockwise polygon in the garment's own
frame: x across the garment, y along it with the neck (or waist) at +y,
centred on the origin. Sizes are those of children's garments (about age
8) so that every category lies flat inside the simulated camera's view of
a 1.3 x 1.0 m table; ``scale`` draws larger or smaller instances.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from shapely.geometry import Polygon
from shapely.validation import explain_validity

from drivers.errors import GarmentError

CATEGORIES = ("tshirt", "long_sleeve", "pants", "skirt", "dress", "jumpsuit", "towel")

MIN_AREA_M2 = 0.01
# The legs of trousers meet in a rounded crotch, not a point: the inseams
# end this far apart. A pointed notch would put the cloth of the two legs
# within the flex's collision thickness of each other while lying flat, and
# the sheet would push itself apart at rest.
CROTCH_GAP_M = 0.03


@dataclass(frozen=True)
class GarmentOutline:
    name: str
    category: str  # a catalogue category, or "custom" for a user's file
    polygon_m: np.ndarray  # (N, 2), counter-clockwise, centred on the origin

    @property
    def area_m2(self) -> float:
        return float(Polygon(self.polygon_m).area)

    @property
    def extent_m(self) -> tuple[float, float]:
        span = self.polygon_m.max(axis=0) - self.polygon_m.min(axis=0)
        return float(span[0]), float(span[1])


def _mirror(right_half: list[tuple[float, float]]) -> np.ndarray:
    """Close a left-right symmetric outline from its right half.

    ``right_half`` runs from the top centre (x = 0) down the right side to
    the bottom centre (x = 0); the left half is its mirror image.
    """
    right = np.asarray(right_half, dtype=float)
    left = right[-2:0:-1] * np.array([-1.0, 1.0])
    # top centre -> right side -> bottom centre -> left side: clockwise in a
    # y-up frame, so reverse it.
    return np.concatenate([right, left])[::-1]


def _tshirt(p: dict[str, float]) -> np.ndarray:
    w, length, sl, sw, nw, nd = (p[k] for k in ("body_w", "length", "sleeve_l", "sleeve_w", "neck_w", "neck_d"))
    top = length / 2
    drop = 0.05 * length  # shoulder slope
    ang = np.deg2rad(p.get("sleeve_angle_deg", 30.0))  # sleeve below horizontal
    shoulder = np.array([w / 2, top - drop])
    along = np.array([np.cos(ang), -np.sin(ang)])
    normal = np.array([np.sin(ang), np.cos(ang)])
    cuff_top = shoulder + along * sl
    cuff_bottom = cuff_top - normal * sw
    armpit = np.array([w / 2, top - drop - sw / np.cos(ang) * 0.9])
    return _mirror(
        [
            (0.0, top - nd),
            (nw / 2, top),
            tuple(shoulder),
            tuple(cuff_top),
            tuple(cuff_bottom),
            tuple(armpit),
            (w / 2, -top),
            (0.0, -top),
        ]
    )


def _pants(p: dict[str, float]) -> np.ndarray:
    waist, length, hem, crotch = (p[k] for k in ("waist_w", "length", "hem_w", "crotch_d"))
    top = length / 2
    spread = p.get("leg_spread", 0.04)
    outer_bottom = waist / 2 + spread
    return _mirror(
        [
            (0.0, top),
            (waist / 2, top),
            (waist / 2 + 0.02, top - crotch),
            (outer_bottom, -top),
            (outer_bottom - hem, -top),
            (CROTCH_GAP_M / 2, top - crotch),
            (0.0, top - crotch),
        ]
    )


def _skirt(p: dict[str, float]) -> np.ndarray:
    waist, hem, length = (p[k] for k in ("waist_w", "hem_w", "length"))
    top = length / 2
    return _mirror([(0.0, top), (waist / 2, top), (hem / 2, -top), (0.0, -top)])


def _dress(p: dict[str, float]) -> np.ndarray:
    chest, hem, length, strap, nd = (p[k] for k in ("chest_w", "hem_w", "length", "strap_w", "neck_d"))
    top = length / 2
    arm = 0.22 * length  # armhole depth
    return _mirror(
        [
            (0.0, top - nd),
            (chest / 2 - strap, top),
            (chest / 2, top),
            (chest / 2 - 0.01, top - arm),
            (chest / 2 - 0.02, top - 0.45 * length),  # waist
            (hem / 2, -top),
            (0.0, -top),
        ]
    )


def _jumpsuit(p: dict[str, float]) -> np.ndarray:
    w, length, sl, sw, nd, hem, crotch = (
        p[k] for k in ("body_w", "length", "sleeve_l", "sleeve_w", "neck_d", "hem_w", "crotch_d")
    )
    top = length / 2
    drop = 0.03 * length
    return _mirror(
        [
            (0.0, top - nd),
            (0.08, top),
            (w / 2, top - drop),
            (w / 2 + sl, top - drop - 0.03),
            (w / 2 + sl, top - drop - 0.03 - sw),
            (w / 2, top - drop - sw - 0.02),
            (w / 2 + 0.02, -top),
            (w / 2 + 0.02 - hem, -top),
            (CROTCH_GAP_M / 2, -top + crotch),
            (0.0, -top + crotch),
        ]
    )


def _towel(p: dict[str, float]) -> np.ndarray:
    w, h = p["width"], p["height"]
    return np.array([[-w / 2, -h / 2], [w / 2, -h / 2], [w / 2, h / 2], [-w / 2, h / 2]])


# Nominal parameters in metres (children's sizes, see the module docstring).
_CATALOGUE: dict[str, tuple[dict[str, float], object]] = {
    "tshirt": (
        dict(body_w=0.40, length=0.50, sleeve_l=0.15, sleeve_w=0.14, neck_w=0.15, neck_d=0.06, sleeve_angle_deg=25.0),
        _tshirt,
    ),
    "long_sleeve": (
        dict(body_w=0.36, length=0.46, sleeve_l=0.36, sleeve_w=0.11, neck_w=0.14, neck_d=0.05, sleeve_angle_deg=40.0),
        _tshirt,
    ),
    "pants": (dict(waist_w=0.32, length=0.62, hem_w=0.14, crotch_d=0.22, leg_spread=0.05), _pants),
    "skirt": (dict(waist_w=0.30, hem_w=0.52, length=0.40), _skirt),
    "dress": (dict(chest_w=0.32, hem_w=0.56, length=0.68, strap_w=0.05, neck_d=0.10), _dress),
    "jumpsuit": (
        dict(body_w=0.34, length=0.78, sleeve_l=0.10, sleeve_w=0.11, neck_d=0.05, hem_w=0.13, crotch_d=0.34),
        _jumpsuit,
    ),
    "towel": (dict(width=0.50, height=0.36), _towel),
}


def catalogue_outline(category: str, seed: int | None = None, variation: float = 0.1) -> GarmentOutline:
    """The outline of a catalogue garment.

    With a seed, the overall size and each proportion are drawn within
    +-``variation`` (relative) of the nominal values; without, nominal.
    """
    if category not in _CATALOGUE:
        raise GarmentError(
            f"unknown garment category {category!r}; choose one of {', '.join(CATEGORIES)} "
            "or pass --garment-file with your own outline"
        )
    params, make = _CATALOGUE[category]
    params = dict(params)
    if seed is not None:
        rng = np.random.default_rng(seed)
        size = 1.0 + rng.uniform(-variation, variation)
        for key in params:
            if key.endswith("_deg"):
                params[key] += rng.uniform(-5.0, 5.0)
            else:
                params[key] *= size * (1.0 + rng.uniform(-variation / 2, variation / 2))
    polygon = make(params)  # type: ignore[operator]
    name = category if seed is None else f"{category}#{seed}"
    return validate_outline(polygon, name=name, category=category)


# A garment's outline needs a few hundred points at most; more only costs meshing time and memory.
MAX_OUTLINE_POINTS = 5000


def validate_outline(
    polygon_m: np.ndarray,
    name: str = "custom",
    category: str = "custom",
    max_extent_m: tuple[float, float] | None = None,
) -> GarmentOutline:
    """Check a polygon and return it centred and counter-clockwise.

    Raises GarmentError saying what is wrong: too few points, not closed
    into a simple polygon (self-intersecting), too small, or larger than
    the table.
    """
    pts = np.asarray(polygon_m, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise GarmentError(f"outline {name!r}: expected a list of [x, y] points in metres, got shape {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise GarmentError(f"outline {name!r}: contains non-finite coordinates")
    if len(pts) >= 2 and np.allclose(pts[0], pts[-1]):
        pts = pts[:-1]  # an explicitly closed ring: drop the repeated point
    if len(pts) < 3:
        raise GarmentError(f"outline {name!r}: needs at least 3 distinct points, got {len(pts)}")
    if len(pts) > MAX_OUTLINE_POINTS:
        raise GarmentError(f"outline {name!r} has {len(pts)} points; at most {MAX_OUTLINE_POINTS} (the mesh keeps "
                           "one vertex per few centimetres of outline anyway): simplify it, e.g. with shapely's simplify")
    poly = Polygon(pts)
    if not poly.is_valid:
        raise GarmentError(
            f"outline {name!r} is not a simple closed polygon ({explain_validity(poly)}); "
            "check that its edges do not cross and no point repeats"
        )
    if poly.area < MIN_AREA_M2:
        raise GarmentError(
            f"outline {name!r} has an area of {poly.area:.4f} m^2, below {MIN_AREA_M2} m^2; "
            "coordinates must be in metres (not millimetres or pixels scaled down)"
        )
    if max_extent_m is not None:
        span = pts.max(axis=0) - pts.min(axis=0)
        if span[0] > max_extent_m[0] or span[1] > max_extent_m[1]:
            raise GarmentError(
                f"outline {name!r} spans {span[0]:.2f} x {span[1]:.2f} m, larger than the table "
                f"({max_extent_m[0]:.2f} x {max_extent_m[1]:.2f} m); are the coordinates in metres?"
            )
    if not poly.exterior.is_ccw:
        pts = pts[::-1]
    centroid = np.array(poly.centroid.coords[0])
    return GarmentOutline(name=name, category=category, polygon_m=pts - centroid)


def load_outline_file(path: Path, max_extent_m: tuple[float, float] | None = None) -> GarmentOutline:
    """Read a user's outline: JSON ``{"name": ..., "polygon_m": [[x, y], ...]}``.

    A bare list of points is accepted too.
    """
    if Path(path).is_dir():
        raise GarmentError(f"garment file {path} is a folder; give the JSON file")
    try:
        raw = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise GarmentError(f"garment file {path} does not exist") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise GarmentError(f"garment file {path} is not valid JSON: {exc}") from None
    if isinstance(raw, list):
        raw = {"polygon_m": raw}
    if not isinstance(raw, dict) or "polygon_m" not in raw:
        raise GarmentError(
            f'garment file {path} needs a "polygon_m" list of [x, y] points in metres '
            '(e.g. {"name": "my shirt", "polygon_m": [[0, 0], [0.4, 0], [0.4, 0.5], [0, 0.5]]})'
        )
    try:
        pts = np.asarray(raw["polygon_m"], dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise GarmentError(f"garment file {path}: polygon_m must be a list of [x, y] number pairs") from None
    name = str(raw.get("name", Path(path).stem))
    try:
        return validate_outline(pts, name=name, category="custom", max_extent_m=max_extent_m)
    except GarmentError as exc:
        raise GarmentError(f"garment file {path}: {exc}") from None
