"""Ground-truth coverage from the simulator state."""

from __future__ import annotations

import logging

import numpy as np
import shapely
from shapely.errors import GEOSException

log = logging.getLogger(__name__)

# The snap grid of the fallback union: a tenth of a micrometre moves a garment's area by about
# perimeter x 1e-7 m, a millionth of it, far below one pixel of any camera here.
SNAP_GRID_M = 1e-7


def projected_area_m2(vertices_xy: np.ndarray, triangles: np.ndarray) -> float:
    """Exact area of the union of the mesh's triangles projected on the table.

    Overlapping layers count once, which is what a camera looking down sees.
    (A raster at 2 mm over-counts a flat garment's area by 1 % along its
    outline; the exact union costs about 20 ms on 700 triangles.)
    """
    polygons = shapely.polygons(vertices_xy[triangles])
    # Folded triangles can project to slivers of zero area; drop them so the
    # union is not asked to merge degenerate rings.
    polygons = polygons[shapely.area(polygons) > 1e-12]
    try:
        return float(shapely.union_all(polygons).area)
    except GEOSException as exc:
        # Nearly coincident edges of a tight fold can defeat the floating-point overlay ("found non-noded
        # intersection"); snap rounding onto a fine grid is robust. Only then, so every other area stays exact.
        log.warning("coverage: exact union failed (%s); using the union snapped to %g m", str(exc)[:80], SNAP_GRID_M)
        return float(shapely.union_all(polygons, grid_size=SNAP_GRID_M).area)
