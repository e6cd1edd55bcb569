"""Ground-truth coverage from the simulator state."""

from __future__ import annotations

import numpy as np
import shapely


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
    return float(shapely.union_all(polygons).area)
