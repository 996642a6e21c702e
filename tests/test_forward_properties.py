"""Properties of the forward model and the batched Viterbi on random inputs.

Meshes are built here, not by the library: perturbed structured squares (each cell cut on a
random diagonal, interior nodes moved by up to a quarter cell) and perturbed ring disks,
with random point electrodes on the boundary (or random two-node CEM electrodes) and
log-uniform element conductivities over two decades. Each property is an identity of the
continuum model that the discretisation keeps exactly, so the tolerances are round-off
ones: the Cholesky solves of these systems (a few hundred unknowns, conductivity ratios
up to 100) lose at most about 1e-12 relative, checked against 1e-9.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from eittrack_rs import _core

# Deterministic in CI: the same examples on every run.
PROPERTY = settings(
    derandomize=True,
    max_examples=15,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow],
)


def _square_mesh(rng: np.random.Generator, n: int):
    """(nodes, elements, boundary node indices) of a perturbed n x n grid on [0, 1]^2."""
    x, y = np.meshgrid(np.linspace(0, 1, n + 1), np.linspace(0, 1, n + 1))
    nodes = np.column_stack([x.ravel(), y.ravel()])
    interior = (nodes > 0).all(1) & (nodes < 1).all(1)
    nodes[interior] += rng.uniform(-0.25, 0.25, (interior.sum(), 2)) / n
    k = lambda i, j: i * (n + 1) + j  # noqa: E731
    tris = []
    for i in range(n):
        for j in range(n):
            a, b, c, d = k(i, j), k(i, j + 1), k(i + 1, j + 1), k(i + 1, j)
            tris += [[a, b, c], [a, c, d]] if rng.random() < 0.5 else [[a, b, d], [b, c, d]]
    return nodes, np.array(tris, dtype=np.int64), np.flatnonzero(~interior)


def _disk_mesh(rng: np.random.Generator, rings: int):
    """A ring disk with its interior nodes moved radially and tangentially."""
    base = _core.ring_disk(rings, 6)
    nodes = base.nodes.copy()
    r = np.hypot(*nodes.T)
    interior = (r > 1e-12) & (r < 1 - 1e-9)
    nodes[interior] *= 1 + rng.uniform(-0.2, 0.2, (interior.sum(), 1)) / rings
    boundary = np.unique(base.boundary_edges)
    return nodes, base.elements, boundary


@st.composite
def problems(draw, cem=False):
    """A random mesh, electrodes, conductivities and a random drive/measure quadruple."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    if draw(st.booleans()):
        nodes, elements, boundary = _square_mesh(rng, int(rng.integers(3, 9)))
    else:
        nodes, elements, boundary = _disk_mesh(rng, int(rng.integers(2, 6)))
    n_el = int(rng.integers(4, 9))
    if cem:
        mesh = _core.Mesh(nodes, elements, [[int(b)] for b in boundary[:2]])
        edges = mesh.boundary_edges
        pick = rng.choice(len(edges), size=len(edges), replace=False)
        used, electrodes = set(), []
        for e in edges[pick]:
            if not used & set(e.tolist()) and len(electrodes) < n_el:
                electrodes.append([int(v) for v in e])
                used |= set(e.tolist())
    else:
        electrodes = [[int(v)] for v in rng.choice(boundary, size=n_el, replace=False)]
    mesh = _core.Mesh(nodes, elements, electrodes)
    sigma = np.exp(rng.uniform(np.log(0.1), np.log(10.0), mesh.n_elements))
    a, b, c, d = (int(v) for v in rng.choice(len(electrodes), size=4, replace=False))
    return mesh, sigma, (a, b, c, d), rng


def _rel(a, b):
    return float(np.max(np.abs(np.asarray(a) - b)) / np.max(np.abs(b)))


@PROPERTY
@given(problems())
def test_reciprocity(problem):
    """Drive a-b / measure c-d equals drive c-d / measure a-b (K is symmetric)."""
    mesh, sigma, (a, b, c, d), _ = problem
    prot = _core.Protocol([[a, b], [c, d]], [[[c, d]], [[a, b]]], mesh.n_electrodes)
    v = _core.ForwardModel(mesh, prot).solve(sigma)
    assert abs(v[0] - v[1]) <= 1e-9 * max(abs(v[0]), 1e-300)


@PROPERTY
@given(problems(cem=True), st.floats(0.002, 0.05))
def test_reciprocity_cem(problem, z):
    """The same with complete electrodes and a random contact impedance."""
    mesh, sigma, (a, b, c, d), _ = problem
    prot = _core.Protocol([[a, b], [c, d]], [[[c, d]], [[a, b]]], mesh.n_electrodes)
    v = _core.ForwardModel(mesh, prot, np.array([z])).solve(sigma)
    assert abs(v[0] - v[1]) <= 1e-9 * max(abs(v[0]), 1e-300)


@PROPERTY
@given(problems(), st.floats(0.01, 100.0))
def test_scaling_with_sigma(problem, c):
    """v(c sigma) = v(sigma) / c: the voltages are homogeneous of degree -1 in sigma."""
    mesh, sigma, _, _ = problem
    prot = _core.Protocol.pyeit_std(mesh.n_electrodes, 1, 1)
    fm = _core.ForwardModel(mesh, prot)
    assert _rel(fm.solve(c * sigma), fm.solve(sigma) / c) < 1e-9


@PROPERTY
@given(problems(cem=True), st.floats(0.01, 100.0))
def test_scaling_with_sigma_cem(problem, c):
    """With complete electrodes the contact impedance scales too: v(c sigma, z / c) = v / c."""
    mesh, sigma, _, _ = problem
    prot = _core.Protocol.pyeit_std(mesh.n_electrodes, 1, 1)
    z = np.full(mesh.n_electrodes, 0.01)
    v = _core.ForwardModel(mesh, prot, z).solve(sigma)
    vc = _core.ForwardModel(mesh, prot, z / c).solve(c * sigma)
    assert _rel(vc, v / c) < 1e-9


def _stiffness(mesh, sigma):
    """The P1 stiffness matrix assembled here in scipy (independent of the library)."""
    p, t = mesh.nodes, mesh.elements
    x, y = p[t, 0], p[t, 1]
    # Hat-function gradients: b_i = y_j - y_k, c_i = x_k - x_j over (i, j, k) cyclic.
    bb = np.stack([y[:, 1] - y[:, 2], y[:, 2] - y[:, 0], y[:, 0] - y[:, 1]], 1)
    cc = np.stack([x[:, 2] - x[:, 1], x[:, 0] - x[:, 2], x[:, 1] - x[:, 0]], 1)
    area = 0.5 * np.abs(bb[:, 0] * cc[:, 1] - bb[:, 1] * cc[:, 0])
    ke = (bb[:, :, None] * bb[:, None, :] + cc[:, :, None] * cc[:, None, :]) / (4 * area)[
        :, None, None
    ]
    ke *= sigma[:, None, None]
    rows = np.repeat(t, 3, axis=1).ravel()
    cols = np.tile(t, 3).ravel()
    n = len(p)
    return sp.csr_matrix((ke.ravel(), (rows, cols)), shape=(n, n))


@PROPERTY
@given(problems())
def test_currents_sum_to_zero(problem):
    """The library's voltages are those of a potential whose nodal residual K u is +1 at
    the driving electrode, -1 at the sinking one and 0 at every other node, the grounded
    node included (the injected currents sum to zero, so no current leaves through the
    ground). K is assembled here in scipy; u is solved with one node grounded, then the
    residual is checked on all rows and the library's voltages against u's differences."""
    mesh, sigma, (a, b, c, d), _ = problem
    elec = [int(e[0]) for e in mesh.electrodes]
    prot = _core.Protocol([[a, b]], [[[c, d], [d, a], [b, c]]], mesh.n_electrodes)
    v = _core.ForwardModel(mesh, prot).solve(sigma)
    k = _stiffness(mesh, sigma)
    f = np.zeros(mesh.n_nodes)
    f[elec[a]], f[elec[b]] = 1.0, -1.0
    ground = next(i for i in range(mesh.n_nodes) if i not in elec)
    keep = np.arange(mesh.n_nodes) != ground
    u = np.zeros(mesh.n_nodes)
    u[keep] = spla.spsolve(k[keep][:, keep].tocsc(), f[keep])
    residual = k @ u - f
    assert np.abs(residual).max() < 1e-9 * np.abs(k).max() * np.abs(u).max()
    ref = [u[elec[c]] - u[elec[d]], u[elec[d]] - u[elec[a]], u[elec[b]] - u[elec[c]]]
    assert _rel(v, np.array(ref)) < 1e-9


def _random_transition(rng, m):
    """A random sparse column-stochastic matrix with a full diagonal (so every sequence of
    states can stay put) and ties among equal off-diagonal weights."""
    dense = (rng.random((m, m)) < 0.3) * rng.integers(1, 3, (m, m)).astype(float)
    np.fill_diagonal(dense, 1.0)
    dense /= dense.sum(0)
    p = sp.csc_matrix(dense)
    return _core.Transition(
        m, p.indptr.astype(np.int64), p.indices.astype(np.int64), p.data.astype(float)
    )


@settings(derandomize=True, max_examples=25, deadline=None, database=None)
@given(
    st.integers(0, 2**32 - 1),
    st.sampled_from([1, 7, 8, 9, 17]),
    st.integers(1, 12),
    st.booleans(),
)
def test_viterbi_batch_equals_viterbi(seed, b, t, mesh_rule):
    """viterbi_batch (sequences in lockstep lanes) returns, sequence by sequence, exactly
    viterbi's path and score (bit-identical: the same additions in the same order), with
    emissions drawn from a few levels (ties everywhere) and about 5% -inf entries; an
    infeasible sequence is an error in both."""
    rng = np.random.default_rng(seed)
    if mesh_rule:
        tr = _core.Transition.neighbour(_core.ring_disk(2, 8))
    else:
        tr = _random_transition(rng, int(rng.integers(2, 30)))
    m = tr.n_states
    le = -0.75 * rng.integers(0, 4, (b, t, m)).astype(float)
    le[rng.random((b, t, m)) < 0.05] = -np.inf
    prior = np.full(m, -np.log(m))
    single = []
    for s in range(b):
        try:
            single.append(_core.viterbi(le[s], tr, prior))
        except _core.EitError:
            single.append(None)
    if any(r is None for r in single):
        with pytest.raises(_core.EitError, match="log_emission"):
            _core.viterbi_batch(le, tr, prior)
        return
    paths, scores = _core.viterbi_batch(le, tr, prior)
    for s, (path, score) in enumerate(single):
        assert np.array_equal(paths[s], path), f"sequence {s}"
        assert scores[s] == score, f"sequence {s}"
