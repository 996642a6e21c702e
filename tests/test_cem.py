"""Complete electrode model (CEM), and point-electrode convergence to the analytic disk.

The CEM for electrodes e_l with contact impedance z_l, currents I_l (sum 0), conductivity s:

    div(s grad u) = 0 in the domain,     s du/dn = 0 off the electrodes,
    u + z_l s du/dn = U_l on e_l,        int_{e_l} s du/dn ds = I_l.

Independent references: closed-form solutions (the rectangle, the unit disk with point
electrodes), a scikit-fem + scipy SuperLU assembly of the same discrete CEM, the gap model as
z -> infinity (scikit-fem), and self-convergence under mesh refinement.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spl
from checks import raises_named, rel

import eittrack_rs as et


def order(h, err) -> float:
    """Slope of the least-squares line through (log h, log err)."""
    return float(np.polyfit(np.log(h), np.log(err), 1)[0])


# --------------------------------------------------------------------------- (a) rectangle


def rectangle_mesh(lx: float, w: float, nx: int, ny: int, jitter: float = 0.0, seed: int = 0):
    """Lx x W rectangle, nx x ny cells cut into two triangles each; interior nodes moved by
    up to ``jitter`` cell sizes (the exact solution is linear, so P1 stays exact on any
    mesh). Electrode 0 = all nodes on x = 0, electrode 1 = all nodes on x = Lx."""
    x, y = np.linspace(0, lx, nx + 1), np.linspace(0, w, ny + 1)
    xx, yy = np.meshgrid(x, y, indexing="ij")
    nodes = np.column_stack([xx.ravel(), yy.ravel()])
    i, j = np.meshgrid(np.arange(nx + 1), np.arange(ny + 1), indexing="ij")
    inner = ((i > 0) & (i < nx) & (j > 0) & (j < ny)).ravel()
    rng = np.random.default_rng(seed)
    d = rng.uniform(-jitter, jitter, (inner.sum(), 2)) * [lx / nx, w / ny]
    nodes[inner] += d

    def idx(a, b):
        return a * (ny + 1) + b

    tri = []
    for a in range(nx):
        for b in range(ny):
            p, q, r, s = idx(a, b), idx(a + 1, b), idx(a + 1, b + 1), idx(a, b + 1)
            tri += [[p, q, r], [p, r, s]] if (a + b) % 2 else [[p, q, s], [q, r, s]]
    left = [idx(0, b) for b in range(ny + 1)]
    right = [idx(nx, b) for b in range(ny + 1)]
    return et.Mesh(nodes, np.array(tri), [left, right])


@pytest.mark.parametrize(
    ("s", "z"),
    [(1.0, 0.01), (2.5, 0.3), (0.1, 5.0), (7.0, 1e-4), (1.0, (0.02, 0.5))],
)
@pytest.mark.parametrize("jitter", [0.0, 0.3])
def test_rectangle_exact(s, z, jitter):
    """Reference: the exact CEM solution on a rectangle with full-face electrodes on the two
    short sides. Current I = 1 flows uniformly along x, u is linear in x, and each contact
    adds z_l I/W: V = U_0 - U_1 = I (Lx/(s W) + (z_0 + z_1)/W) (= Lx/(sW) + 2z/W for equal
    z). P1 elements represent the linear u exactly on any triangulation (here also with
    jittered interior nodes), and the electrode integrals are exact on straight edges, so
    the only error is rounding: rel <= 1e-10 (measured 5e-15 to 5e-13)."""
    lx, w = 3.0, 0.7
    m = rectangle_mesh(lx, w, 12, 5, jitter=jitter)
    p = et.Protocol([[0, 1]], [[[0, 1]]])
    zs = np.broadcast_to(np.asarray(z, dtype=float), (2,))
    v = et.ForwardModel(m, p, contact_impedance=z).solve(s)
    exact = lx / (s * w) + zs.sum() / w
    assert v.shape == (1,)
    assert abs(v[0] - exact) <= 1e-10 * exact
    # Reversing the measurement pair flips the sign; a non-uniform conductivity that only
    # varies along x gives the series resistance int dx / (s(x) W).
    v_rev = et.ForwardModel(m, et.Protocol([[0, 1]], [[[1, 0]]]), contact_impedance=z).solve(s)
    assert abs(v_rev[0] + exact) <= 1e-10 * exact


def test_rectangle_layered_conductivity():
    """Reference: resistors in series. With s = s_k in the k-th of nx columns of cells
    (a piecewise-constant s(x), which P1 still captures exactly: u is piecewise linear in x
    with kinks on the mesh lines), V = sum_k (Lx/nx)/(s_k W) + 2 z/W; rel <= 1e-10."""
    lx, w, nx, ny, z = 2.0, 1.0, 8, 4, 0.05
    m = rectangle_mesh(lx, w, nx, ny)
    col = np.floor(m.centroids[:, 0] / (lx / nx)).astype(int)
    s_col = np.random.default_rng(1).uniform(0.3, 3.0, nx)
    v = et.ForwardModel(m, et.Protocol([[0, 1]], [[[0, 1]]]), contact_impedance=z).solve(s_col[col])
    exact = np.sum((lx / nx) / (s_col * w)) + 2 * z / w
    assert abs(v[0] - exact) <= 1e-10 * exact


# --------------------------------------------------------------------------- (b) unit disk

L = 16


def disk_potential(theta, theta_a, theta_b, s=1.0):
    """Boundary potential of the unit disk (conductivity s), +1 A into the boundary point at
    theta_a and out at theta_b (Neumann data I delta_a - I delta_b):
    u(theta) = (1/(pi s)) ln(|sin((theta - theta_b)/2)| / |sin((theta - theta_a)/2)|) + C,
    from the Neumann function of the disk, -(1/(pi s)) ln|x - y| on the boundary
    (|x - y| = 2 |sin((theta_x - theta_y)/2)|)."""
    with np.errstate(divide="ignore"):  # infinite at the driven electrodes, never used
        ratio = np.abs(np.sin((theta - theta_b) / 2)) / np.abs(np.sin((theta - theta_a) / 2))
        return np.log(ratio) / (np.pi * s)


def disk_protocol() -> et.Protocol:
    """Three drive pairs (opposite, skew, adjacent); per drive, the driven pair itself plus
    adjacent pairs between the other electrodes and one long pair."""
    drive = [[0, 8], [3, 9], [5, 6]]
    meas = []
    for a, b in drive:
        o = [k for k in range(L) if k not in (a, b)]
        meas.append([[a, b]] + [[o[i + 1], o[i]] for i in range(len(o) - 1)] + [[o[0], o[-1]]])
    return et.Protocol(drive, meas, n_electrodes=L)


def node_angles(mesh, idx):
    xy = mesh.nodes[np.asarray(idx)]
    return np.arctan2(xy[:, 1], xy[:, 0])


def test_disk_point_electrodes_converge_to_analytic():
    """Reference: the analytic point-electrode potential of the unit disk (``disk_potential``,
    evaluated at the actual node angles of the electrodes), for voltage differences between
    electrodes that carry no current. Meshes: ``ring_disk_mesh(n, 16)``, h = 1/n for
    n = 8, 16, 24, 32 (384 to 6,144 triangles; n a multiple of 8 puts every electrode
    exactly at its angle, so all levels see the same geometry).

    Expected order ~2: P1 FEM nodal errors away from the (logarithmic) source singularities
    are O(h^2) (local error estimates; the singularity is a fixed distance 2 pi/16 from the
    measuring electrodes), and the inscribed polygon perturbs the domain by O(h^2). The
    log-log slope of the max error over the measured pairs must lie in [1.5, 2.7] (measured
    2.3; local orders 2.5, 2.15, 2.08, approaching 2), as must the order between the two
    finest meshes; the finest mesh must be within 1e-3 of the analytic values relative to
    their max (measured 3e-4).
    """
    prot = disk_protocol()
    rows = prot.rows()
    a, b, n, m = rows.T
    free = (n != a) & (n != b) & (m != a) & (m != b)
    s = 2.0
    ns = [8, 16, 24, 32]
    err, scale = [], []
    for nr in ns:
        mesh = et.ring_disk_mesh(nr, L)
        th = node_angles(mesh, np.concatenate(mesh.electrodes))
        exact = disk_potential(th[n], th[a], th[b], s) - disk_potential(th[m], th[a], th[b], s)
        v = et.ForwardModel(mesh, prot).solve(s)
        err.append(np.abs(v - exact)[free].max())
        scale.append(np.abs(exact[free]).max())
    h = 1.0 / np.array(ns)
    p = order(h, err)
    assert p >= 1.5 and p <= 2.7, (p, err)
    p_last = np.log(err[-2] / err[-1]) / np.log(h[-2] / h[-1])
    assert p_last >= 1.5 and p_last <= 2.7, (p_last, err)
    assert err[-1] <= 1e-3 * scale[-1], (err, scale)


def ring_cem_mesh(n_rings: int, width: float) -> et.Mesh:
    """``ring_disk_mesh(n_rings)`` with CEM electrodes: electrode l = the consecutive boundary
    nodes within width/2 (arc length on the unit circle) of pyEIT's angle pi - 2 pi l / 16."""
    base = et.ring_disk_mesh(n_rings, L)
    bnd = np.unique(base.boundary_edges)
    th = node_angles(base, bnd)
    centre = np.pi - 2 * np.pi * np.arange(L) / L
    els = []
    for c in centre:
        d = np.abs(np.angle(np.exp(1j * (th - c))))
        els.append(bnd[d <= width / 2 + 1e-9])
    return et.Mesh(base.nodes, base.elements, els)


def test_disk_cem_self_convergence():
    """Reference: self-convergence. CEM electrodes of fixed arc width w = 2 pi/24 (exactly
    3, 5, 9 boundary nodes on ``ring_disk_mesh`` with n = 8, 16, 32 rings; h = 1/n), z = 0.1,
    s = 1. The analytic point-electrode formula only holds up to the electrode width for
    the CEM, so the convergence check is of successive differences:
    order = log2(|v_8 - v_16| / |v_16 - v_32|).

    Electrodes carrying no current: order ~2 (as for point electrodes; measured ~2.2),
    asserted in [1.5, 2.7]. The driven pair is slower, ~1.6 measured: its current density
    jumps from ~I/|e| to 0 at the electrode edges, where the boundary condition switches
    from Robin to Neumann, so u ~ r log r there (u in H^{2-eps} only) and the voltage error
    is O(h^2 |log h|^k), whose local slope at these h is 1.4-1.7; asserted in [1.2, 2.7].
    Sanity check on the modelling: the finest CEM voltages between non-driven electrodes
    agree with the point-electrode formula within 2% (measured 0.4%, the width effect).
    """
    w = 2 * np.pi / 24
    prot = disk_protocol()
    rows = prot.rows()
    a, b, n, m = rows.T
    driven = (n == a) & (m == b)
    ns = [8, 16, 32]
    vs = []
    for nr in ns:
        mesh = ring_cem_mesh(nr, w)
        assert [len(e) for e in mesh.electrodes] == [nr // 4 + 1] * L
        vs.append(et.ForwardModel(mesh, prot, contact_impedance=0.1).solve(1.0))
    d1, d2 = np.abs(vs[0] - vs[1]), np.abs(vs[1] - vs[2])
    p_free = np.log2(d1[~driven].max() / d2[~driven].max())
    p_driven = np.log2(d1[driven].max() / d2[driven].max())
    assert p_free >= 1.5 and p_free <= 2.7, p_free
    assert p_driven >= 1.2 and p_driven <= 2.7, p_driven

    point = et.ring_disk_mesh(ns[-1], L)
    th = node_angles(point, np.concatenate(point.electrodes))
    exact = disk_potential(th[n], th[a], th[b]) - disk_potential(th[m], th[a], th[b])
    assert rel(vs[-1][~driven], exact[~driven]) <= 0.02


# --------------------------------------------------------------------------- scikit-fem CEM


@pytest.fixture(scope="module")
def cem_disk():
    """pyEIT-distmesh unit disk with 16 CEM electrodes of width 0.2 (``disk_mesh``), and
    its scikit-fem twin: P1 basis, per-electrode boundary mass matrices M_l and load vectors
    b_l = int_{e_l} phi_i ds, electrode lengths |e_l| = sum(b_l)."""
    skfem = pytest.importorskip("skfem")
    from skfem.helpers import dot, grad

    mesh = et.disk_mesh(16, h0=0.1, electrode_width=0.2, seed=0)
    sk = skfem.MeshTri(mesh.nodes.T.copy(), mesh.elements.T.copy())
    # scikit-fem keeps the node order: P1 dof i is node i.
    np.testing.assert_array_equal(sk.p.T, mesh.nodes)
    basis = skfem.Basis(sk, skfem.ElementTriP1())
    basis0 = basis.with_element(skfem.ElementTriP0())

    @skfem.BilinearForm
    def stiffness(u, v, w):
        return w["s"] * dot(grad(u), grad(v))

    @skfem.BilinearForm
    def mass(u, v, w):
        return u * v

    @skfem.LinearForm
    def one(v, w):
        return v

    facets = np.sort(sk.facets.T, axis=1)
    boundary = {tuple(e) for e in np.sort(mesh.boundary_edges, axis=1)}
    masses, loads = [], []
    for e in mesh.electrodes:
        es = set(e.tolist())
        idx = [
            k
            for k, (i, j) in enumerate(facets)
            if i in es and j in es and (int(i), int(j)) in boundary
        ]
        assert len(idx) == len(e) - 1
        fb = skfem.FacetBasis(sk, skfem.ElementTriP1(), facets=np.array(idx))
        masses.append(skfem.asm(mass, fb))
        loads.append(skfem.asm(one, fb))
    lengths = np.array([b.sum() for b in loads])

    def stiff(sigma):
        return skfem.asm(
            stiffness, basis, s=basis0.interpolate(np.broadcast_to(sigma, (mesh.n_elements,)))
        )

    return dict(mesh=mesh, stiff=stiff, masses=masses, loads=loads, lengths=lengths)


def skfem_cem_transfer(d, sigma, z) -> np.ndarray:
    """(L, L): U_n for +1 A into electrode l (node 0 grounded), from the CEM system
    [[K + sum_l M_l / z_l, -b_l / z_l], [-b_l^T / z_l, |e_l| / z_l]] [u; U] = [0; I]."""
    k = d["stiff"](sigma)
    n, nl = k.shape[0], len(d["loads"])
    z = np.broadcast_to(z, (nl,))
    a = k + sum(mm / zl for mm, zl in zip(d["masses"], z))
    b = sp.csr_matrix(np.column_stack([-bl / zl for bl, zl in zip(d["loads"], z)]))
    dd = sp.diags(d["lengths"] / z)
    full = sp.bmat([[a, b], [b.T, dd]]).tocsc()
    keep = np.arange(1, n + nl)
    rhs = np.zeros((n + nl, nl))
    rhs[n + np.arange(nl), np.arange(nl)] = 1.0
    x = np.zeros_like(rhs)
    x[keep] = spl.splu(full[keep][:, keep]).solve(rhs[keep])
    return x[n:]


def protocol_voltages(r: np.ndarray, rows: np.ndarray) -> np.ndarray:
    a, b, n, m = rows.T
    return r[n, a] - r[n, b] - r[m, a] + r[m, b]


def test_cem_equals_scikit_fem(cem_disk):
    """Reference: scikit-fem assembly of the discrete CEM (P1 stiffness with element-wise
    conductivity, boundary mass and load on the electrode edges) solved by scipy's SuperLU,
    on the same mesh, random conductivity and per-electrode contact impedances. The same
    discrete system, so rel <= 1e-10 (measured ~3e-14); also with scalar z and the default
    z = 0.01 (``et.DEFAULT_CONTACT_IMPEDANCE``)."""
    mesh = cem_disk["mesh"]
    prot = et.Protocol.opposite_adjacent(16)
    rng = np.random.default_rng(21)
    sigma = rng.uniform(0.5, 2.0, mesh.n_elements)
    z = rng.uniform(0.005, 0.05, 16)
    ref = protocol_voltages(skfem_cem_transfer(cem_disk, sigma, z), prot.rows())
    assert rel(et.ForwardModel(mesh, prot, contact_impedance=z).solve(sigma), ref) <= 1e-10

    assert et.DEFAULT_CONTACT_IMPEDANCE == 0.01
    ref = protocol_voltages(skfem_cem_transfer(cem_disk, sigma, 0.01), prot.rows())
    assert rel(et.ForwardModel(mesh, prot).solve(sigma), ref) <= 1e-10
    assert rel(et.ForwardModel(mesh, prot, contact_impedance=0.01).solve(sigma), ref) <= 1e-10
    np.testing.assert_array_equal(
        et.ForwardModel(mesh, prot, contact_impedance=np.full(16, 0.01)).solve(sigma),
        et.ForwardModel(mesh, prot, contact_impedance=0.01).solve(sigma),
    )


def test_cem_jacobian_dictionary_reciprocity(cem_disk):
    """References for the CEM: central finite differences of ``solve`` for the Jacobian
    (h = 1e-4 s_k, rel <= 1e-5 per column, see test_forward), ``solve_many`` for the
    dictionary (rel <= 1e-9 per row, every 10th element) and reciprocity (the CEM system
    is symmetric: swapping drive and measurement pairs gives the same value, rel <= 1e-12).
    """
    mesh = cem_disk["mesh"]
    fwd = et.ForwardModel(mesh, contact_impedance=0.02)
    rng = np.random.default_rng(22)
    sigma = rng.uniform(0.5, 2.0, mesh.n_elements)
    jac = fwd.jacobian(sigma)
    ks = rng.choice(mesh.n_elements, 5, replace=False)
    hs = 1e-4 * sigma[ks]
    plus = np.tile(sigma, (5, 1))
    minus = plus.copy()
    plus[np.arange(5), ks] += hs
    minus[np.arange(5), ks] -= hs
    fd = (fwd.solve_many(plus) - fwd.solve_many(minus)) / (2 * hs[:, None])
    for i, k in enumerate(ks):
        assert rel(jac[:, k], fd[i]) <= 1e-5, k

    rows = np.arange(0, mesh.n_elements, 10)
    d = fwd.dictionary(sigma, 100.0)
    s = np.tile(sigma, (len(rows), 1))
    s[np.arange(len(rows)), rows] = 100.0
    ref = fwd.solve_many(s)
    assert (np.abs(d[rows] - ref).max(axis=1) / np.abs(ref).max(axis=1)).max() <= 1e-9

    pairs = [(0, 8), (2, 5), (11, 3)]
    drive, meas = [], []
    for i, p in enumerate(pairs):
        for q in pairs[i + 1 :]:
            drive += [p, q]
            meas += [[q], [p]]
    v = et.ForwardModel(mesh, et.Protocol(drive, meas, 16), contact_impedance=0.02).solve(sigma)
    assert rel(v[0::2], v[1::2]) <= 1e-12


# --------------------------------------------------------------------------- (c) gap model


def test_large_contact_impedance_gap_model(cem_disk):
    """Reference: the gap model, computed with scikit-fem on the same mesh.

    Integrating the CEM's Robin condition over e_l gives, exactly (also for P1, whose edge
    integrals are exact): U_l = z_l I_l / |e_l| + mean_{e_l}(u). As z -> infinity the
    current density (U_l - u)/z_l = I_l/|e_l| + (mean(u) - u)/z_l becomes uniform, and u
    tends to u_gap, the Neumann solution with flux I_l/|e_l| on each e_l, with an O(1/z)
    error. Hence for every measured pair (n, m)

        V_nm - (z_n I_n/|e_n| - z_m I_m/|e_m|) -> mean_{e_n}(u_gap) - mean_{e_m}(u_gap),

    at rate 1/z. Checked with per-electrode z_l = z c_l (c_l in [0.5, 2]) for
    z = 10 ... 1e4: the error falls by a factor 10 +- 1.5 per decade, and is <= 1e-6
    relative at z = 1e4 (measured ~2e-7; beyond ~1e6 the subtraction of z I/|e| ~ 1e7 from
    V costs too many digits)."""
    mesh, loads, lengths = cem_disk["mesh"], cem_disk["loads"], cem_disk["lengths"]
    # Gap model: Neumann problem, node 0 grounded, mean potential under each electrode.
    k = cem_disk["stiff"](1.0).tocsc()
    nn = k.shape[0]
    keep = np.arange(1, nn)
    lu = spl.splu(k[keep][:, keep])
    drive = [[0, 8], [2, 7]]
    meas = [[[0, 8], [1, 2], [3, 4], [12, 11]], [[2, 7], [0, 15], [5, 4], [10, 13]]]
    prot = et.Protocol(drive, meas, n_electrodes=16)
    rows = prot.rows()
    means = {}
    for a, b in drive:
        f = loads[a] / lengths[a] - loads[b] / lengths[b]
        u = np.zeros(nn)
        u[keep] = lu.solve(f[keep])
        means[(a, b)] = np.array([bl @ u for bl in loads]) / lengths
    gap = np.array([means[(a, b)][n] - means[(a, b)][m] for a, b, n, m in rows])

    c = np.random.default_rng(23).uniform(0.5, 2.0, 16)

    def current(a, b, e):
        return float(e == a) - float(e == b)

    errs = []
    zs = [1e1, 1e2, 1e3, 1e4]
    for z in zs:
        zl = z * c
        v = et.ForwardModel(mesh, prot, contact_impedance=zl).solve(1.0)
        contact = np.array(
            [
                zl[n] * current(a, b, n) / lengths[n] - zl[m] * current(a, b, m) / lengths[m]
                for a, b, n, m in rows
            ]
        )
        errs.append(rel(v - contact, gap))
    ratios = np.array(errs[:-1]) / np.array(errs[1:])
    assert np.all((ratios > 8.5) & (ratios < 11.5)), (errs, ratios)
    assert errs[-1] <= 1e-6, errs


# --------------------------------------------------------------------------- bad input


def test_contact_impedance_validation(cem_disk):
    """Reference: the contract. A scalar or one value per electrode (L = 16); other lengths,
    2-D arrays, zero, negative or non-finite values raise ValueError naming
    ``contact_impedance``; complex values raise TypeError."""
    mesh = cem_disk["mesh"]
    z = np.full(16, 0.01)
    for bad in (np.full(3, 0.01), np.full(17, 0.01), np.zeros(0), z.reshape(4, 4)):
        raises_named(ValueError, "contact_impedance", et.ForwardModel, mesh, None, bad)
    for bad in (0.0, -0.01, np.nan, np.inf, np.r_[z[:-1], 0.0], np.r_[-1.0, z[1:]]):
        raises_named(ValueError, "contact_impedance", et.ForwardModel, mesh, None, bad)
    raises_named(TypeError, "contact_impedance", et.ForwardModel, mesh, None, 0.01 + 0j)
    # Directly to the core (no Python checks): still a ValueError, not a crash.
    core_prot = et.Protocol.opposite_adjacent(16)
    with pytest.raises(et.EitError, match="^contact_impedance:"):
        et._core.ForwardModel(mesh, core_prot, np.full(5, 0.01))
    with pytest.raises(et.EitError, match="^contact_impedance:"):
        et._core.ForwardModel(mesh, core_prot, np.full(16, -1.0))


def test_cem_bad_sigma(cem_disk):
    """The CEM model checks sigma like the point model: NaN, zero, wrong length raise."""
    fwd = et.ForwardModel(cem_disk["mesh"])
    n = cem_disk["mesh"].n_elements
    raises_named(ValueError, "sigma", fwd.solve, np.full(n, np.nan))
    raises_named(ValueError, "sigma", fwd.solve, np.r_[0.0, np.ones(n - 1)])
    raises_named(ValueError, "sigma", fwd.jacobian, np.ones(n + 1))
