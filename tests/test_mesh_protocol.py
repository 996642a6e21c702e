"""Mesh and Protocol: validation, geometry, adjacency and pyEIT-compatible protocols.

References are independent of the package: numpy formulas and brute-force set computations
on the mesh arrays, and pyEIT 1.2.4's ``protocol.create`` for the protocols. Integer and
set results must match exactly; floating-point geometry (centroids, areas: a few flops per
element on O(1) coordinates) to 1e-14.
"""

from __future__ import annotations

import numpy as np
import pytest
from checks import raises_named, rel

import eittrack_rs as et

# A unit square cut into 4 triangles around a centre node: nodes 0..3 on the boundary
# (counter-clockwise), node 4 inside.
SQ_NODES = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5]], dtype=float)
SQ_ELEMS = np.array([[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]])
SQ_ELEC = [[0], [2]]


# --------------------------------------------------------------------------- mesh validation


def test_square_mesh_is_valid():
    """Reference: the hand-built square itself (4 counter-clockwise triangles, area 1/4 each)."""
    m = et.Mesh(SQ_NODES, SQ_ELEMS, SQ_ELEC)
    assert (m.n_nodes, m.n_elements, m.n_electrodes, m.n_reoriented) == (5, 4, 2, 0)
    np.testing.assert_allclose(m.areas, 0.25, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(m.elements, SQ_ELEMS)


MESH_CASES = [
    (
        "element index out of range",
        ValueError,
        "elements",
        (SQ_NODES, np.array([[0, 1, 5], [1, 2, 4], [2, 3, 4], [3, 0, 4]]), SQ_ELEC),
    ),
    ("negative element index", ValueError, "elements", (SQ_NODES, -SQ_ELEMS, SQ_ELEC)),
    (
        "repeated index in a triangle",
        ValueError,
        "elements",
        (SQ_NODES, np.array([[0, 1, 1], [1, 2, 4], [2, 3, 4], [3, 0, 4]]), SQ_ELEC),
    ),
    (
        "degenerate (collinear) triangle",
        ValueError,
        "elements",
        (np.vstack([SQ_NODES, [2, 0]]), np.vstack([SQ_ELEMS, [1, 5, 0]]), SQ_ELEC),
    ),
    (
        "disconnected mesh (a second, separate triangle)",
        ValueError,
        "elements",
        (
            np.vstack([SQ_NODES, [[3, 3], [4, 3], [3, 4]]]),
            np.vstack([SQ_ELEMS, [5, 6, 7]]),
            SQ_ELEC,
        ),
    ),
    ("no triangles", ValueError, "elements", (SQ_NODES, np.zeros((0, 3), int), SQ_ELEC)),
    ("elements with 2 columns", ValueError, "elements", (SQ_NODES, SQ_ELEMS[:, :2], SQ_ELEC)),
    (
        "non-integral element indices",
        TypeError,
        "elements",
        (SQ_NODES, SQ_ELEMS + 0.5, SQ_ELEC),
    ),
    (
        "string element indices",
        TypeError,
        "elements",
        (SQ_NODES, SQ_ELEMS.astype(str), SQ_ELEC),
    ),
    ("unused node", ValueError, "nodes", (np.vstack([SQ_NODES, [3, 3]]), SQ_ELEMS, SQ_ELEC)),
    (
        "NaN coordinate",
        ValueError,
        "nodes",
        (np.where(SQ_NODES == 1, np.nan, SQ_NODES), SQ_ELEMS, SQ_ELEC),
    ),
    (
        "inf coordinate",
        ValueError,
        "nodes",
        (np.where(SQ_NODES == 1, np.inf, SQ_NODES), SQ_ELEMS, SQ_ELEC),
    ),
    ("complex nodes", TypeError, "nodes", (SQ_NODES.astype(complex), SQ_ELEMS, SQ_ELEC)),
    ("string nodes", TypeError, "nodes", (SQ_NODES.astype(str), SQ_ELEMS, SQ_ELEC)),
    (
        "nodes with 3 columns",
        ValueError,
        "nodes",
        (np.hstack([SQ_NODES, SQ_NODES[:, :1]]), SQ_ELEMS, SQ_ELEC),
    ),
    ("nodes 1-D", ValueError, "nodes", (SQ_NODES.ravel(), SQ_ELEMS, SQ_ELEC)),
    ("electrode node inside", ValueError, "electrodes", (SQ_NODES, SQ_ELEMS, [[0], [4]])),
    ("one electrode", ValueError, "electrodes", (SQ_NODES, SQ_ELEMS, [[0]])),
    ("node in two electrodes", ValueError, "electrodes", (SQ_NODES, SQ_ELEMS, [[0], [0]])),
    (
        "node in two CEM electrodes",
        ValueError,
        "electrodes",
        (SQ_NODES, SQ_ELEMS, [[0, 1], [1, 2]]),
    ),
    ("electrode node out of range", ValueError, "electrodes", (SQ_NODES, SQ_ELEMS, [[0], [9]])),
    ("negative electrode node", ValueError, "electrodes", (SQ_NODES, SQ_ELEMS, [[0], [-1]])),
    ("empty electrode", ValueError, "electrodes", (SQ_NODES, SQ_ELEMS, [[], [2]])),
    (
        "CEM electrode not along consecutive boundary nodes",
        ValueError,
        "electrodes",
        (SQ_NODES, SQ_ELEMS, [[0, 2], [1, 3]]),
    ),
    (
        "non-integral electrode index",
        TypeError,
        "electrodes",
        (SQ_NODES, SQ_ELEMS, [[0.5], [2]]),
    ),
    ("string electrodes", TypeError, "electrodes", (SQ_NODES, SQ_ELEMS, "ab")),
]


@pytest.mark.parametrize(
    ("case", "exc", "name", "args"), MESH_CASES, ids=[c[0] for c in MESH_CASES]
)
def test_mesh_validation(case, exc, name, args):
    """Reference: the definition of a valid mesh (``Mesh`` docstring). Each bad input raises
    ``ValueError`` (or ``TypeError`` for a wrong dtype) whose message starts with the name of
    the offending argument; nothing is silently accepted, cast or reshaped."""
    raises_named(exc, name, et.Mesh, *args)


def test_mesh_errors_are_eit_errors():
    """Rust-side validation errors arrive as ``et.EitError``, a ``ValueError`` subclass."""
    assert issubclass(et.EitError, ValueError)
    assert issubclass(et.SingularSystemError, et.EitError)
    with pytest.raises(et.EitError):
        et.Mesh(SQ_NODES, SQ_ELEMS, [[0], [4]])


def test_reoriented_triangles_give_identical_model(pyeit_mesh_293):
    """Reference: the same mesh with every triangle counter-clockwise. Flipping the node order
    of some triangles (clockwise) must be detected and fixed: ``n_reoriented`` counts them,
    areas stay positive and equal, element indices are kept, and the forward voltages and the
    Jacobian are unchanged up to rounding (1e-12: only the summation order of the assembly
    changes)."""
    node = np.asarray(pyeit_mesh_293.node)[:, :2]
    tri = np.asarray(pyeit_mesh_293.element)
    el = [[int(i)] for i in pyeit_mesh_293.el_pos]
    base = et.Mesh(node, tri, el)
    assert base.n_reoriented == 0

    rng = np.random.default_rng(7)
    flip = rng.random(len(tri)) < 0.4
    flipped = tri.copy()
    flipped[flip] = flipped[flip][:, [0, 2, 1]]
    m = et.Mesh(node, flipped, el)
    assert m.n_reoriented == int(flip.sum()) > 0
    assert (m.areas > 0).all()
    np.testing.assert_allclose(m.areas, base.areas, rtol=1e-14)
    np.testing.assert_allclose(m.centroids, base.centroids, rtol=0, atol=1e-15)
    # Same triangles in the same slots (as node sets).
    np.testing.assert_array_equal(np.sort(m.elements, axis=1), np.sort(tri, axis=1))
    # Every stored triangle is counter-clockwise.
    p = node[m.elements]
    cross = (p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1]) - (p[:, 1, 1] - p[:, 0, 1]) * (
        p[:, 2, 0] - p[:, 0, 0]
    )
    assert (cross > 0).all()

    sigma = rng.uniform(0.5, 2.0, len(tri))
    f0, f1 = et.ForwardModel(base), et.ForwardModel(m)
    assert rel(f1.solve(sigma), f0.solve(sigma)) <= 1e-12
    assert rel(f1.jacobian(sigma), f0.jacobian(sigma)) <= 1e-12


def test_all_clockwise_square():
    """Reference: the square mesh, all four triangles given clockwise."""
    m = et.Mesh(SQ_NODES, SQ_ELEMS[:, [0, 2, 1]], SQ_ELEC)
    assert m.n_reoriented == 4
    np.testing.assert_allclose(m.areas, 0.25, rtol=0, atol=1e-15)


# --------------------------------------------------------------------------- geometry


@pytest.fixture(scope="module")
def mesh_293(pyeit_mesh_293):
    return et.Mesh.from_pyeit(pyeit_mesh_293)


def test_from_pyeit_copies_arrays(pyeit_mesh_293, mesh_293):
    """Reference: the pyEIT mesh's own arrays (node x, y; element; el_pos)."""
    np.testing.assert_array_equal(mesh_293.nodes, np.asarray(pyeit_mesh_293.node)[:, :2])
    np.testing.assert_array_equal(mesh_293.elements, pyeit_mesh_293.element)
    np.testing.assert_array_equal(
        np.concatenate(mesh_293.electrodes), np.asarray(pyeit_mesh_293.el_pos)
    )
    assert mesh_293.n_electrodes == 16


def test_centroids_and_areas(pyeit_mesh_293, mesh_293):
    """Reference: numpy, centroid = mean of the 3 vertices, area = |cross product| / 2; and the
    areas sum to the area of the inscribed polygon pyEIT meshes (within 1e-12 of the sum).
    Tolerance 1e-14: a handful of flops on O(1) coordinates."""
    p = np.asarray(pyeit_mesh_293.node)[:, :2][np.asarray(pyeit_mesh_293.element)]
    cen = p.mean(axis=1)
    d1, d2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    area = 0.5 * np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])
    np.testing.assert_allclose(mesh_293.centroids, cen, rtol=0, atol=1e-14)
    np.testing.assert_allclose(mesh_293.areas, area, rtol=1e-13, atol=0)
    assert mesh_293.centroids.shape == (mesh_293.n_elements, 2)
    # Total area: the polygon spanned by the boundary nodes (shoelace formula), < pi.
    nodes = mesh_293.nodes
    b = np.unique(mesh_293.boundary_edges)
    ang = np.arctan2(nodes[b, 1], nodes[b, 0])
    ring = nodes[b][np.argsort(ang)]
    x, y = ring[:, 0], ring[:, 1]
    shoelace = 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
    assert abs(mesh_293.areas.sum() - shoelace) <= 1e-12
    assert 0.95 * np.pi < shoelace < np.pi


def brute_force_adjacency(tri: np.ndarray) -> np.ndarray:
    """S[i, j] = 1 when triangles i != j share any node, by comparing all vertex pairs."""
    share = (tri[:, None, :, None] == tri[None, :, None, :]).any(axis=(2, 3))
    np.fill_diagonal(share, False)
    return share


@pytest.mark.parametrize("fixture", ["pyeit_mesh_293", "pyeit_mesh_153"])
def test_adjacency_brute_force(fixture, request):
    """Reference: brute-force numpy "share any node" over all pairs of pyEIT triangles (edge
    neighbours share two nodes, so they are included). Exact equality, symmetry, zero
    diagonal, unit weights."""
    pm = request.getfixturevalue(fixture)
    mesh = et.Mesh.from_pyeit(pm)
    s = mesh.adjacency()
    assert s.shape == (mesh.n_elements, mesh.n_elements)
    dense = s.toarray()
    assert set(np.unique(dense)) <= {0.0, 1.0}
    np.testing.assert_array_equal(dense.astype(bool), brute_force_adjacency(np.asarray(pm.element)))
    np.testing.assert_array_equal(dense, dense.T)
    assert np.all(np.diag(dense) == 0)
    # Every triangle of a connected mesh has a neighbour; at least its 3 edge neighbours
    # inside the disk (boundary triangles have fewer).
    assert (dense.sum(axis=0) >= 1).all()


def test_boundary_edges(pyeit_mesh_293, mesh_293):
    """Reference: numpy, the triangle edges that occur exactly once. For a disk the boundary
    is one closed polygon: as many edges as boundary nodes, each boundary node in exactly two
    edges, and (pyEIT projects them) every boundary node on the unit circle."""
    tri = np.asarray(pyeit_mesh_293.element)
    edges = np.sort(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), axis=1)
    uniq, count = np.unique(edges, axis=0, return_counts=True)
    ref = {tuple(e) for e in uniq[count == 1]}
    got = {tuple(e) for e in np.sort(mesh_293.boundary_edges, axis=1)}
    assert got == ref
    b_nodes, deg = np.unique(mesh_293.boundary_edges, return_counts=True)
    assert len(mesh_293.boundary_edges) == len(b_nodes)
    assert (deg == 2).all()
    r = np.hypot(*mesh_293.nodes[b_nodes].T)
    assert np.abs(r - 1).max() < 1e-6
    # And every node on the circle is a boundary node.
    r_all = np.hypot(*mesh_293.nodes.T)
    assert set(np.flatnonzero(r_all > 1 - 1e-6)) == set(b_nodes)


@pytest.mark.parametrize("n_rings", [1, 3, 8])
def test_ring_disk_mesh(n_rings):
    """Reference: the construction (``ring_disk_mesh`` docstring): 6 n^2 triangles tiling the
    inscribed 6n-gon (area (6n/2) sin(2 pi/(6n))), 6n boundary edges, point electrodes on
    the boundary nodes nearest pyEIT's angles pi - 2 pi l / L."""
    L = 6 if n_rings == 1 else 16
    m = et.ring_disk_mesh(n_rings, L)
    assert m.n_elements == 6 * n_rings**2
    assert len(m.boundary_edges) == 6 * n_rings
    k = 6 * n_rings
    assert abs(m.areas.sum() - 0.5 * k * np.sin(2 * np.pi / k)) < 1e-12
    el = np.concatenate(m.electrodes)
    th = np.arctan2(m.nodes[el, 1], m.nodes[el, 0])
    target = np.pi - 2 * np.pi * np.arange(L) / L
    gap = np.abs(np.angle(np.exp(1j * (th - target))))
    assert gap.max() <= np.pi / k + 1e-12


def test_disk_mesh_point_and_cem(pyeit_create):
    """Reference: pyEIT ``mesh.create`` at the same seed (point electrodes: identical arrays);
    with ``electrode_width`` every electrode is a set of consecutive boundary nodes within
    half the width of its centre angle."""
    m = et.disk_mesh(16, h0=0.2, seed=3)
    ref = pyeit_create(0.2, seed=3)
    np.testing.assert_array_equal(m.nodes, np.asarray(ref.node)[:, :2])
    np.testing.assert_array_equal(m.elements, ref.element)
    np.testing.assert_array_equal(np.concatenate(m.electrodes), ref.el_pos)

    w = 0.25
    c = et.disk_mesh(16, h0=0.2, electrode_width=w, seed=3)
    assert c.n_electrodes == 16
    centre = np.pi - 2 * np.pi * np.arange(16) / 16
    for e, a in zip(c.electrodes, centre):
        assert len(e) >= 2
        th = np.arctan2(c.nodes[e, 1], c.nodes[e, 0])
        assert np.abs(np.angle(np.exp(1j * (th - a)))).max() <= w / 2 + 1e-9
    raises_named(ValueError, "electrode_width", et.disk_mesh, 16, 0.2, 0.5)
    raises_named(ValueError, "h0", et.disk_mesh, 16, -0.1)
    raises_named(ValueError, "n_electrodes", et.disk_mesh, 1)


# --------------------------------------------------------------------------- protocol


def pyeit_rows(p) -> np.ndarray:
    """(a, b, n, m) per measurement from a pyEIT protocol, in pyEIT's order."""
    ex = np.asarray(p.ex_mat)
    meas = np.asarray(p.meas_mat)
    rows = []
    if meas.ndim == 3:
        for k, (a, b) in enumerate(ex):
            rows += [(a, b, n, m) for n, m in meas[k]]
    else:  # newer pyEIT: (n, m, pattern) rows
        for n, m, k in meas:
            rows.append((ex[k][0], ex[k][1], n, m))
    return np.array(rows, dtype=np.int64)


@pytest.mark.parametrize("width", [None, 0.2])
def test_refined_mesh_splits_every_triangle_in_four(width):
    """Reference: the parent triangles themselves. Every child lies inside its parent (its
    centroid's barycentric coordinates in the parent are all positive) with a quarter of
    its area (to rounding, 1e-12 relative); the domain's area is unchanged; old nodes keep
    their indices; a CEM electrode gains exactly the midpoints of its boundary edges."""
    mesh = et.disk_mesh(16, h0=0.3, electrode_width=width)
    fine = mesh.refined(2)
    assert fine.n_elements == 16 * mesh.n_elements
    np.testing.assert_array_equal(fine.nodes[: mesh.n_nodes], mesh.nodes)
    np.testing.assert_allclose(fine.areas.sum(), mesh.areas.sum(), rtol=1e-12)
    parent = np.arange(fine.n_elements) // 16
    np.testing.assert_allclose(fine.areas, mesh.areas[parent] / 16, rtol=1e-12)
    tri = mesh.nodes[mesh.elements[parent]]  # (E', 3, 2)
    t = np.stack([tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]], axis=2)
    lam = np.linalg.solve(t, (fine.centroids - tri[:, 0])[..., None])[..., 0]
    bary = np.column_stack([1 - lam.sum(axis=1), lam])
    assert (bary > 0).all()
    for coarse, e in zip(mesh.electrodes, fine.electrodes):
        expected = len(coarse) if len(coarse) == 1 else 4 * (len(coarse) - 1) + 1
        assert len(e) == expected and list(e[: len(coarse)]) == list(coarse)
    assert mesh.refined(0).n_elements == mesh.n_elements
    with pytest.raises(ValueError, match="levels"):
        mesh.refined(-1)
    with pytest.raises(ValueError, match="levels"):
        mesh.refined(20)


def test_opposite_adjacent_equals_pyeit(pyeit_protocol_opposite):
    """Reference: pyEIT ``protocol.create(16, 8, 1, "std")``: identical rows, order and sign
    (192 rows: 16 opposite drives x 12 adjacent pairs (j+1, j) not touching a driven
    electrode)."""
    p = et.Protocol.opposite_adjacent(16)
    assert p.n_meas == 192
    rows = p.rows()
    np.testing.assert_array_equal(rows, pyeit_rows(pyeit_protocol_opposite))
    assert rows.shape == (192, 4)
    # The convention in words, checked independently of pyEIT.
    a, b, n, m = rows.T
    assert ((b - a) % 16 == 8).all()
    assert ((n - m) % 16 == 1).all()
    assert ((n != a) & (n != b) & (m != a) & (m != b)).all()


def test_adjacent_equals_pyeit(pyeit_protocol_adjacent):
    """Reference: pyEIT ``protocol.create(16, 1, 1, "std")``: 208 rows (13 per pattern)."""
    p = et.Protocol.adjacent(16)
    assert p.n_meas == 208
    np.testing.assert_array_equal(p.rows(), pyeit_rows(pyeit_protocol_adjacent))


@pytest.mark.parametrize(("n_el", "dist", "step"), [(16, 3, 1), (16, 8, 2), (8, 4, 1), (32, 16, 1)])
def test_pyeit_std_other_settings(n_el, dist, step):
    """Reference: pyEIT ``protocol.create(n_el, dist, step, "std")`` for settings beyond the
    two named constructors (the core builder both of them use)."""
    protocol = pytest.importorskip("pyeit.eit.protocol")
    ours = et._core.Protocol.pyeit_std(n_el, dist, step)
    np.testing.assert_array_equal(ours.rows(), pyeit_rows(protocol.create(n_el, dist, step, "std")))


def test_protocol_from_pyeit_round_trip(pyeit_protocol_opposite, pyeit_protocol_adjacent):
    """Reference: the pyEIT protocol's own ex_mat / meas_mat; a round trip through our
    Protocol keeps drive pairs, measurement pairs and the row order."""
    for pp in (pyeit_protocol_opposite, pyeit_protocol_adjacent):
        ours = et.Protocol.from_pyeit(pp)
        np.testing.assert_array_equal(ours.rows(), pyeit_rows(pp))
        np.testing.assert_array_equal(ours.drive_pairs, pp.ex_mat)
        again = et.Protocol(ours.drive_pairs, ours.meas_pairs, ours.n_electrodes)
        np.testing.assert_array_equal(again.rows(), ours.rows())
        assert ours.n_electrodes == 16
    assert et.Protocol.from_pyeit(ours) is ours


def test_custom_protocol_rows():
    """Reference: the definition, row (a, b, n, m) per measurement pair, pattern by pattern."""
    p = et.Protocol([[0, 8], [3, 9]], [[[1, 2], [5, 4]], [[0, 1]]], n_electrodes=16)
    np.testing.assert_array_equal(p.rows(), [[0, 8, 1, 2], [0, 8, 5, 4], [3, 9, 0, 1]])
    assert p.n_meas == 3
    assert p.n_electrodes == 16


@pytest.mark.parametrize(
    ("name", "args"),
    [
        ("drive_pairs", ([[0, 16]], [[[1, 2]]], 16)),
        ("drive_pairs", ([[3, 3]], [[[1, 2]]], 16)),
        ("drive_pairs", ([[-1, 3]], [[[1, 2]]], 16)),
        ("drive_pairs", ([[0, 1, 2]], [[[1, 2]]], 16)),
        ("drive_pairs", (np.zeros((0, 2), int), [], 16)),
        ("meas_pairs", ([[0, 8]], [[[1, 17]]], 16)),
        ("meas_pairs", ([[0, 8]], [[[5, 5]]], 16)),
        ("meas_pairs", ([[0, 8], [1, 9]], [[[2, 3]]], 16)),
        ("meas_pairs", ([[0, 8]], [[[-2, 3]]], 16)),
    ],
)
def test_protocol_bad_pairs(name, args):
    """Reference: the definition of a pair (two distinct electrodes in 0..L-1) and one list
    of measurement pairs per drive pattern: each violation raises ValueError naming it."""
    raises_named(ValueError, name, et.Protocol, *args)


def test_protocol_needs_more_electrodes_than_mesh(pyeit_mesh_153):
    """A protocol over 32 electrodes on a 16-electrode mesh is refused by the forward model."""
    raises_named(
        ValueError, "protocol", et.ForwardModel, pyeit_mesh_153, et.Protocol.opposite_adjacent(32)
    )
    raises_named(ValueError, "n_electrodes", et.Protocol.opposite_adjacent, 15)
