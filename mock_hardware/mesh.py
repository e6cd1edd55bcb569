"""Quality triangle meshes of garment outlines (Shewchuk's Triangle)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import triangle

from drivers.errors import GarmentError
from mock_hardware.garments import GarmentOutline

DEFAULT_TARGET_VERTICES = 400


@dataclass(frozen=True)
class GarmentMesh:
    vertices_m: np.ndarray  # (V, 2) in the garment frame
    triangles: np.ndarray  # (T, 3) vertex indices, counter-clockwise

    @property
    def area_m2(self) -> float:
        a, b, c = (self.vertices_m[self.triangles[:, i]] for i in range(3))
        cross = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
        return float(0.5 * cross.sum())

    @property
    def edges(self) -> np.ndarray:
        e = np.concatenate([self.triangles[:, [0, 1]], self.triangles[:, [1, 2]], self.triangles[:, [2, 0]]])
        return np.unique(np.sort(e, axis=1), axis=0)


def _triangulate(polygon: np.ndarray, max_area: float) -> dict:
    n = len(polygon)
    segments = np.stack([np.arange(n), (np.arange(n) + 1) % n], axis=1)
    # p: respect the outline, q30: no angle under 30 degrees, a: area bound.
    return triangle.triangulate({"vertices": polygon, "segments": segments}, f"pq30a{max_area:.8f}")


def mesh_outline(outline: GarmentOutline, target_vertices: int = DEFAULT_TARGET_VERTICES) -> GarmentMesh:
    """Mesh an outline with close to ``target_vertices`` vertices.

    A quality mesh of V vertices has about 2V triangles, so the area bound
    starts at area / (2V) and is corrected twice from the count obtained.
    """
    if target_vertices < 20:
        raise GarmentError(f"a garment mesh needs at least 20 vertices, asked for {target_vertices}")
    area = outline.area_m2
    max_area = area / (1.6 * target_vertices)
    result: dict = {}
    for _ in range(4):
        result = _triangulate(outline.polygon_m, max_area)
        got = len(result["vertices"])
        if abs(got - target_vertices) <= 0.1 * target_vertices:
            break
        max_area *= got / target_vertices
    vertices = np.asarray(result["vertices"], dtype=float)
    triangles = np.asarray(result["triangles"], dtype=np.int64)
    mesh = GarmentMesh(vertices, triangles)
    if mesh.area_m2 < 0:  # Triangle keeps orientation, but be explicit
        mesh = GarmentMesh(vertices, triangles[:, ::-1])
    return mesh
