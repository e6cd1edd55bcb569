"""Even triangle meshes of garment outlines (Shewchuk's Triangle).

The flex's self-collision gives every element a collision thickness of two
vertex radii and skips only pairs of elements that share a vertex. Lying
flat, no two other elements may come that close, or the sheet pushes itself
apart at rest. A quality mesh with an area bound alone (Triangle's ``q``
and ``a``) mixes 16 mm and 50 mm edges and puts such pairs 7-9 mm apart;
so the mesh is made even: the outline split into edges of one length, a
hexagonal lattice of that spacing inside, triangulated by Triangle and
relaxed a few times. Non-adjacent elements then stay >= 12 mm apart on
every catalogue garment at the default size (``min_element_separation``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
import triangle
from shapely.geometry import Polygon

from drivers.errors import GarmentError
from mock_hardware.garments import GarmentOutline

DEFAULT_TARGET_VERTICES = 400
# Lattice points closer than this (in edge lengths) to the outline are dropped:
# nearer, they make slivers against the outline's own vertices.
_INSET_EDGES = 0.55
# Rounds of relaxing the interior vertices towards their neighbours' mean.
_RELAX_ROUNDS = 8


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

    @property
    def mean_edge_m(self) -> float:
        """Mean edge length of the flat mesh: how far apart the cloth's vertices lie."""
        e = self.edges
        return float(np.linalg.norm(self.vertices_m[e[:, 0]] - self.vertices_m[e[:, 1]], axis=1).mean())


def _drop_collinear(polygon: np.ndarray, tol_deg: float = 1e-3) -> np.ndarray:
    """The outline without vertices where it runs straight on (they would make short edges)."""
    incoming = polygon - np.roll(polygon, 1, axis=0)
    outgoing = np.roll(polygon, -1, axis=0) - polygon
    cross = incoming[:, 0] * outgoing[:, 1] - incoming[:, 1] * outgoing[:, 0]
    turn = np.degrees(np.abs(np.arctan2(cross, np.einsum("ij,ij->i", incoming, outgoing))))
    return polygon[turn > tol_deg]


def _split_outline(polygon: np.ndarray, edge_m: float) -> np.ndarray:
    """Points along the outline, each side split into equal pieces of about ``edge_m``."""
    points = []
    for a, b in zip(polygon, np.roll(polygon, -1, axis=0)):
        pieces = max(1, int(np.ceil(np.linalg.norm(b - a) / edge_m - 0.3)))
        points.append(a + (np.arange(pieces) / pieces)[:, None] * (b - a))
    return np.concatenate(points)


def _hex_lattice(shape: Polygon, edge_m: float) -> np.ndarray:
    """Points of a hexagonal lattice of spacing ``edge_m`` inside ``shape``."""
    x0, y0, x1, y1 = shape.bounds
    row_step = edge_m * np.sqrt(3) / 2
    rows = []
    for r, y in enumerate(np.arange(y0 + row_step / 2, y1, row_step)):
        xs = np.arange(x0 + (edge_m / 2 if r % 2 else 0.0), x1, edge_m)
        rows.append(np.column_stack([xs, np.full(len(xs), y)]))
    points = np.concatenate(rows) if rows else np.zeros((0, 2))
    inner = shape.buffer(-_INSET_EDGES * edge_m)
    return points[shapely.contains_xy(inner, points[:, 0], points[:, 1])]


def _relax(vertices: np.ndarray, triangles: np.ndarray, fixed: int) -> np.ndarray:
    """Move each vertex after the first ``fixed`` halfway to its neighbours' mean."""
    e = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    e = np.concatenate([e, e[:, ::-1]])
    total = np.zeros_like(vertices)
    count = np.zeros(len(vertices))
    np.add.at(total, e[:, 0], vertices[e[:, 1]])
    np.add.at(count, e[:, 0], 1.0)
    relaxed = vertices.copy()
    relaxed[fixed:] = 0.5 * vertices[fixed:] + 0.5 * total[fixed:] / count[fixed:, None]
    return relaxed


def even_mesh(polygon: np.ndarray, edge_m: float) -> GarmentMesh:
    """An even mesh of ``polygon`` with edges of about ``edge_m``."""
    outline = _split_outline(_drop_collinear(polygon), edge_m)
    n = len(outline)
    vertices = np.concatenate([outline, _hex_lattice(Polygon(polygon), edge_m)])
    segments = np.stack([np.arange(n), (np.arange(n) + 1) % n], axis=1)
    for round_ in range(_RELAX_ROUNDS + 1):
        # p: a constrained Delaunay triangulation of the points inside the outline, no new points.
        result = triangle.triangulate({"vertices": vertices, "segments": segments}, "p")
        vertices, triangles = np.asarray(result["vertices"], float), np.asarray(result["triangles"], np.int64)
        if round_ < _RELAX_ROUNDS:
            vertices = _relax(vertices, triangles, fixed=n)
    mesh = GarmentMesh(vertices, triangles)
    if mesh.area_m2 < 0:  # Triangle keeps orientation, but be explicit
        mesh = GarmentMesh(vertices, triangles[:, ::-1])
    return mesh


def mesh_outline(outline: GarmentOutline, target_vertices: int = DEFAULT_TARGET_VERTICES) -> GarmentMesh:
    """An even mesh of an outline with close to ``target_vertices`` vertices.

    A hexagonal lattice of spacing L has 2 / (sqrt(3) L^2) points per unit
    area and the outline P / L more; the spacing starts from that count and
    is corrected from the counts obtained.
    """
    if target_vertices < 20:
        raise GarmentError(f"a garment mesh needs at least 20 vertices, asked for {target_vertices}")
    area, perimeter = outline.area_m2, float(Polygon(outline.polygon_m).length)
    # Solve (2 A / sqrt 3) x^2 + P x = N for x = 1 / L.
    a, b = 2 * area / np.sqrt(3), perimeter
    edge = 2 * a / (-b + np.sqrt(b * b + 4 * a * target_vertices))
    mesh = even_mesh(outline.polygon_m, edge)
    for _ in range(4):
        got = len(mesh.vertices_m)
        if abs(got - target_vertices) <= 0.1 * target_vertices:
            break
        edge *= np.sqrt(got / target_vertices)
        mesh = even_mesh(outline.polygon_m, edge)
    return mesh


def min_element_separation(mesh: GarmentMesh, reach_m: float = 0.06) -> float:
    """The closest two triangles of the flat mesh that share no vertex come (m).

    In the plane, the gap between two disjoint triangles is the distance
    from a corner of one to a side of the other. Only pairs whose centres
    are within ``reach_m`` are compared.
    """
    v, t = mesh.vertices_m, mesh.triangles
    i, j = np.triu_indices(len(t), 1)
    centres = v[t].mean(axis=1)
    near = np.linalg.norm(centres[i] - centres[j], axis=1) < reach_m
    i, j = i[near], j[near]
    apart = ~np.any(t[i][:, :, None] == t[j][:, None, :], axis=(1, 2))
    i, j = i[apart], j[apart]
    if len(i) == 0:
        return float("inf")
    gap = np.full(len(i), np.inf)
    for one, other in ((i, j), (j, i)):
        for corner in range(3):
            p = v[t[one, corner]]
            for side in range(3):
                a, b = v[t[other, side]], v[t[other, (side + 1) % 3]]
                ab = b - a
                s = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.einsum("ij,ij->i", ab, ab), 0.0, 1.0)
                gap = np.minimum(gap, np.linalg.norm(a + s[:, None] * ab - p, axis=1))
    return float(gap.min())
