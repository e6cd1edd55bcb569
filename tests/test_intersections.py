"""Self-crossings of a garment mesh: an edge through a triangle, told apart from a fold."""

import numpy as np

from mock_hardware.intersections import crossing_edges, hop_distances, layer_crossings, mesh_edges


def _grid(nx: int = 11, ny: int = 5, size: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """A flat sheet of (nx x ny) vertices split into triangles."""
    xs, ys = np.meshgrid(np.linspace(0, size, nx), np.linspace(0, size * (ny - 1) / (nx - 1), ny))
    verts = np.column_stack([xs.ravel(), ys.ravel(), np.zeros(nx * ny)])
    tris = []
    for j in range(ny - 1):
        for i in range(nx - 1):
            a = j * nx + i
            tris += [(a, a + 1, a + nx + 1), (a, a + nx + 1, a + nx)]
    return verts, np.array(tris)


def _folded(verts: np.ndarray, far_end_z: float) -> np.ndarray:
    """The right half folded over the left; its far end at ``far_end_z``."""
    out = verts.copy()
    right = out[:, 0] > 0.5 + 1e-9
    away = out[right, 0] - 0.5
    out[right, 0] = 0.5 - away
    out[right, 2] = 0.02 + (far_end_z - 0.02) * away / 0.5
    out[np.isclose(out[:, 0], 0.5) & ~right, 2] = 0.01  # the fold line itself, between the layers
    return out


def test_an_edge_through_a_triangle_is_found_and_one_beside_it_is_not():
    verts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0],  # a triangle on the table
                      [0.2, 0.2, -0.5], [0.2, 0.2, 0.5], [0.3, 0.2, 0.5]], float)  # a triangle standing through it
    tris = np.array([[0, 1, 2], [3, 4, 5]])
    found = crossing_edges(verts, tris)
    edges = mesh_edges(tris)
    # Both of its edges that reach below the table pierce the first; the top one does not.
    assert sorted(tuple(int(i) for i in edges[e]) for e in found[:, 0]) == [(3, 4), (3, 5)]
    assert list(found[:, 1]) == [0, 0]
    verts[3:, 0] += 2.0  # moved beside the first
    assert len(crossing_edges(verts, tris)) == 0


def test_a_flat_or_folded_sheet_has_no_crossings_and_one_folded_through_itself_has():
    verts, tris = _grid()
    hops = hop_distances(tris, len(verts))
    assert hops[0, 1] == 1 and hops[0, 12] == 1 and hops[0, 10] == 9  # 9 > max_hops: "beyond"
    assert len(crossing_edges(verts, tris)) == 0
    over = _folded(verts, far_end_z=0.02)  # lies on top of the other half
    assert len(crossing_edges(over, tris)) == 0
    through = _folded(verts, far_end_z=-0.02)  # its far end goes under: through the other layer
    assert layer_crossings(through, tris, hops) >= 5  # one per row of the sheet at least
    assert layer_crossings(through, tris, hops, min_hops=9) < layer_crossings(through, tris, hops)
