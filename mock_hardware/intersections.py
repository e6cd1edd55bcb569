"""Does the garment pass through itself? Edges of the mesh that pierce its triangles.

A triangle mesh intersects itself exactly where an edge crosses a triangle
it does not share a vertex with, so counting such crossings tells a cloth
whose layers went through each other from one that only folded onto
itself (flex self-collision keeps folded layers a vertex radius apart, so
their edges never cross).
"""

from __future__ import annotations

import numpy as np

_EPS = 1e-12
# Crossings this many mesh edges apart or more are layers through each other; nearer, a crease.
LAYER_MIN_HOPS = 3


def mesh_edges(triangles: np.ndarray) -> np.ndarray:
    """The (E, 2) unique undirected edges of (T, 3) triangles."""
    pairs = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    return np.unique(np.sort(pairs, axis=1), axis=0)


def crossing_edges(vertices: np.ndarray, triangles: np.ndarray, chunk: int = 64) -> np.ndarray:
    """(K, 2) pairs (edge index, triangle index) where an edge pierces a triangle
    that shares none of its vertices."""
    edges = mesh_edges(triangles)
    p, q = vertices[edges[:, 0]], vertices[edges[:, 1]]
    a, b, c = (vertices[triangles[:, i]] for i in range(3))
    # Broad phase: the boxes of the edge and the triangle overlap.
    e_lo, e_hi = np.minimum(p, q), np.maximum(p, q)
    t_lo, t_hi = np.minimum(np.minimum(a, b), c), np.maximum(np.maximum(a, b), c)
    e1, e2 = b - a, c - a
    found = []
    for start in range(0, len(edges), chunk):
        sl = slice(start, start + chunk)
        overlap = np.all((e_lo[sl, None] <= t_hi[None]) & (t_lo[None] <= e_hi[sl, None]), axis=2)
        ei, ti = np.nonzero(overlap)
        ei += start
        shares = np.any(edges[ei][:, :, None] == triangles[ti][:, None, :], axis=(1, 2))
        ei, ti = ei[~shares], ti[~shares]
        if len(ei) == 0:
            continue
        # Moller-Trumbore with the segment p->q as the ray, hits with 0 <= t <= 1.
        d = q[ei] - p[ei]
        h = np.cross(d, e2[ti])
        det = np.einsum("ij,ij->i", e1[ti], h)
        ok = np.abs(det) > _EPS
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        s = p[ei] - a[ti]
        u = inv * np.einsum("ij,ij->i", s, h)
        qv = np.cross(s, e1[ti])
        v = inv * np.einsum("ij,ij->i", d, qv)
        t = inv * np.einsum("ij,ij->i", e2[ti], qv)
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t >= 0) & (t <= 1)
        found.append(np.column_stack([ei[hit], ti[hit]]))
    return np.concatenate(found) if found else np.zeros((0, 2), int)


def hop_distances(triangles: np.ndarray, n_vertices: int, max_hops: int = 8) -> np.ndarray:
    """(N, N) number of mesh edges between two vertices (``max_hops + 1`` beyond that)."""
    edges = mesh_edges(triangles)
    step = np.zeros((n_vertices, n_vertices), np.float32)
    step[edges[:, 0], edges[:, 1]] = step[edges[:, 1], edges[:, 0]] = 1.0
    hops = np.full((n_vertices, n_vertices), max_hops + 1, np.int16)
    reach = np.eye(n_vertices, dtype=bool)
    hops[reach] = 0
    for h in range(1, max_hops + 1):
        reach = reach | ((reach.astype(np.float32) @ step) > 0)
        hops[reach & (hops > h)] = h
    return hops


def crossing_separations(vertices: np.ndarray, triangles: np.ndarray, hops: np.ndarray) -> np.ndarray:
    """For each edge piercing a triangle, how many mesh edges apart the two are on the cloth."""
    found = crossing_edges(vertices, triangles)
    e, t = mesh_edges(triangles)[found[:, 0]], triangles[found[:, 1]]
    return hops[e[:, :, None], t[:, None, :]].min(axis=(1, 2))


def layer_crossings(vertices: np.ndarray, triangles: np.ndarray, hops: np.ndarray, min_hops: int = LAYER_MIN_HOPS) -> int:
    """Edges piercing a triangle at least ``min_hops`` edges away on the cloth.

    Nearer crossings are a crease folded past itself within two rings of
    the coarse mesh (flex self-collision skips elements that share a
    vertex); farther ones are one part of the garment gone through another.
    """
    return int(np.sum(crossing_separations(vertices, triangles, hops) >= min_hops))
