"""Point-electrode forward model: voltages, Jacobian, dictionary, bad input.

Independent references: pyEIT 1.2.4 (``EITForward.solve_eit`` and ``compute_jac``: the same
P1 point-electrode model, assembled in numpy and solved by scipy), central finite differences
of our own ``solve``, and physics (reciprocity). Relative errors are
``max |ours - ref| / max |ref|`` over the compared array.
"""

from __future__ import annotations

import numpy as np
import pytest
from checks import raises_named, rel

import eittrack_rs as et


def pyeit_forward(pm, pp):
    fem = pytest.importorskip("pyeit.eit.fem")
    return fem.EITForward(pm, pp)


MESHES = ["pyeit_mesh_293", "pyeit_mesh_153", "pyeit_mesh_5k"]


@pytest.fixture(scope="module")
def model_293(pyeit_mesh_293):
    return et.ForwardModel(et.Mesh.from_pyeit(pyeit_mesh_293))


# --------------------------------------------------------------------------- against pyEIT


@pytest.mark.parametrize("fixture", MESHES)
def test_solve_equals_pyeit(fixture, request, pyeit_protocol_opposite):
    """Reference: pyEIT ``EITForward(m, p).solve_eit(perm)`` on the same pyEIT mesh, for
    random positive element conductivities in [0.2, 5] and the paper's protocol. Both solve
    the same P1 point-electrode system (grounding differs, but voltage differences are
    ground-free), so they agree to rounding: rel <= 1e-9 (measured ~1e-14 to 1e-13; the
    condition number of the stiffness grows like h^-2, ~1e4 at 5,000 elements)."""
    pm = request.getfixturevalue(fixture)
    rng = np.random.default_rng(11)
    perm = rng.uniform(0.2, 5.0, pm.n_elems)
    ref = pyeit_forward(pm, pyeit_protocol_opposite).solve_eit(perm)
    fwd = et.ForwardModel(pm, pyeit_protocol_opposite)  # pyEIT objects accepted directly
    v = fwd.solve(perm)
    assert v.shape == (192,)
    assert rel(v, np.real(ref)) <= 1e-9
    # And the default protocol is the same one.
    assert rel(et.ForwardModel(et.Mesh.from_pyeit(pm)).solve(perm), np.real(ref)) <= 1e-9


def test_solve_equals_pyeit_adjacent(pyeit_mesh_293, pyeit_protocol_adjacent):
    """Reference: pyEIT ``solve_eit`` with the adjacent protocol (208 rows), rel <= 1e-9."""
    perm = np.random.default_rng(5).uniform(0.5, 2.0, pyeit_mesh_293.n_elems)
    ref = pyeit_forward(pyeit_mesh_293, pyeit_protocol_adjacent).solve_eit(perm)
    v = et.ForwardModel(pyeit_mesh_293, et.Protocol.adjacent(16)).solve(perm)
    assert rel(v, np.real(ref)) <= 1e-9


@pytest.mark.parametrize("fixture", MESHES)
def test_jacobian_equals_minus_pyeit(fixture, request, pyeit_protocol_opposite):
    """Reference: pyEIT ``compute_jac(perm)``, which returns -dv/dsigma (its JAC solver uses
    ds = -H (v1 - v0)), so ours must equal ``-jac_pyeit``. pyEIT forms dense inv(K) and
    sums R_e K_e u_e per element; ours uses sparse adjoint solves: rel <= 1e-8 (measured
    ~1e-14 to 1e-13)."""
    pm = request.getfixturevalue(fixture)
    rng = np.random.default_rng(12)
    perm = rng.uniform(0.2, 5.0, pm.n_elems)
    jac_pyeit, v0 = pyeit_forward(pm, pyeit_protocol_opposite).compute_jac(perm)
    j = et.ForwardModel(pm, pyeit_protocol_opposite).jacobian(perm)
    assert j.shape == (192, pm.n_elems)
    assert rel(j, -np.real(jac_pyeit)) <= 1e-8


def test_jacobian_finite_differences(pyeit_mesh_293):
    """Reference: central differences of our own ``solve``, (v(s + h e_k) - v(s - h e_k))/2h
    with h = 1e-4 s_k, for boundary elements (under an electrode: largest sensitivity), the
    centre element and random ones. Truncation error ~ (h/s_k)^2 ~ 1e-8 relative, rounding
    ~ 1e-16 |v| / (h |J_k|) <= 1e-8, so rel <= 1e-5 per column is safe (measured ~4e-9)."""
    mesh = et.Mesh.from_pyeit(pyeit_mesh_293)
    fwd = et.ForwardModel(mesh)
    rng = np.random.default_rng(13)
    sigma = rng.uniform(0.5, 2.0, mesh.n_elements)
    jac = fwd.jacobian(sigma)
    c = mesh.centroids
    el0 = mesh.nodes[mesh.electrodes[0][0]]
    ks = {
        int(np.argmin(np.hypot(*(c - el0).T))),  # next to electrode 0
        int(np.argmin(np.hypot(*c.T))),  # centre
        *rng.choice(mesh.n_elements, 6, replace=False).tolist(),
    }
    ks = sorted(ks)
    plus, minus = [], []
    for k in ks:
        h = 1e-4 * sigma[k]
        s = sigma.copy()
        s[k] += h
        plus.append(s)
        s = sigma.copy()
        s[k] -= h
        minus.append(s)
    vp, vm = fwd.solve_many(np.array(plus)), fwd.solve_many(np.array(minus))
    for i, k in enumerate(ks):
        fd = (vp[i] - vm[i]) / (2e-4 * sigma[k])
        assert rel(jac[:, k], fd) <= 1e-5, k


def test_jacobian_is_linearisation(model_293):
    """Reference: the first-order Taylor expansion v(s + d) ~ v(s) + J d for a small
    smooth perturbation d (|d| = 1e-4 s): the residual is second order, so the linear
    prediction explains the change to ~1e-4 relative."""
    n = model_293.mesh.n_elements
    rng = np.random.default_rng(14)
    sigma = rng.uniform(0.5, 2.0, n)
    d = 1e-4 * sigma * rng.standard_normal(n)
    dv = model_293.solve(sigma + d) - model_293.solve(sigma)
    assert rel(model_293.jacobian(sigma) @ d, dv) <= 1e-3


# --------------------------------------------------------------------------- dictionary


def single_element_sigmas(background: np.ndarray, target: float) -> np.ndarray:
    s = np.tile(background, (len(background), 1))
    np.fill_diagonal(s, target)
    return s


def test_dictionary_equals_solve_every_element(model_293):
    """Reference: ``solve_many`` (full re-factorisation) of the conductivity with element k
    at 1000 and the rest at 1, for *every* element of the 293-element mesh. The dictionary
    uses rank-2 Woodbury updates of one factorisation; with a 1000:1 contrast a few digits
    of the ~1e-16 rounding are lost in the update, so rel <= 1e-9 per row (measured ~2e-12)."""
    n = model_293.mesh.n_elements
    d = model_293.dictionary(1.0, 1000.0)
    assert d.shape == (n, 192)
    ref = model_293.solve_many(single_element_sigmas(np.ones(n), 1000.0))
    errs = np.abs(d - ref).max(axis=1) / np.abs(ref).max(axis=1)
    assert errs.max() <= 1e-9, (errs.argmax(), errs.max())


def test_dictionary_non_uniform_background(model_293):
    """Reference: as above, with a random non-uniform background in [0.5, 2]: every element
    for target 1000, and every 5th element for target 0.01 (an insulating target: the
    update has delta < 0). One element's background already equals the target (its row must
    be the background voltages). rel <= 1e-9 per row (measured ~1e-12)."""
    n = model_293.mesh.n_elements
    rng = np.random.default_rng(15)
    bg = rng.uniform(0.5, 2.0, n)
    for target, rows in ((1000.0, np.arange(n)), (0.01, np.arange(0, n, 5))):
        bgt = bg.copy()
        bgt[5] = target
        d = model_293.dictionary(bgt, target)
        assert d.shape == (n, 192)
        ref = model_293.solve_many(single_element_sigmas(bgt, target)[rows])
        errs = np.abs(d[rows] - ref).max(axis=1) / np.abs(ref).max(axis=1)
        assert errs.max() <= 1e-9, (target, rows[errs.argmax()], errs.max())
        assert rel(d[5], model_293.solve(bgt)) <= 1e-12


def test_dictionary_153(pyeit_mesh_153):
    """Reference: solve_many, on the 153-element mesh (the paper's inverse mesh)."""
    fwd = et.ForwardModel(pyeit_mesh_153)
    n = pyeit_mesh_153.n_elems
    ref = fwd.solve_many(single_element_sigmas(np.ones(n), 50.0))
    d = fwd.dictionary(1.0, 50.0)
    assert (np.abs(d - ref).max(axis=1) / np.abs(ref).max(axis=1)).max() <= 1e-9


# --------------------------------------------------------------------------- consistency


def test_solve_many_equals_repeated_solve(model_293):
    """Reference: ``solve`` called row by row; threads only split the rows (rel <= 1e-14:
    the same arithmetic, so it should be bit-identical)."""
    n = model_293.mesh.n_elements
    sig = np.random.default_rng(16).uniform(0.3, 3.0, (5, n))
    many = model_293.solve_many(sig)
    assert many.shape == (5, 192)
    for threads in (1, 2, 3):
        again = model_293.solve_many(sig, threads=threads)
        np.testing.assert_array_equal(again, many)
    for i in range(5):
        assert rel(many[i], model_293.solve(sig[i])) <= 1e-14
    assert model_293.solve_many(np.zeros((0, n))).shape == (0, 192)


def test_scalar_sigma_equals_constant_array(model_293):
    """Reference: the constant array; and scaling: v(c s) = v(s)/c exactly in exact
    arithmetic (the stiffness is linear in sigma), rel <= 1e-12."""
    n = model_293.mesh.n_elements
    np.testing.assert_array_equal(model_293.solve(2.5), model_293.solve(np.full(n, 2.5)))
    np.testing.assert_array_equal(model_293.jacobian(2.5), model_293.jacobian(np.full(n, 2.5)))
    np.testing.assert_array_equal(model_293.solve(), model_293.solve(np.ones(n)))
    assert rel(model_293.solve(2.5), model_293.solve(1.0) / 2.5) <= 1e-12
    # J(c s) = J(s) / c^2
    assert rel(model_293.jacobian(2.0), model_293.jacobian(1.0) / 4.0) <= 1e-12
    # Integer arrays are accepted (cast without loss).
    np.testing.assert_array_equal(model_293.solve(np.full(n, 2)), model_293.solve(2.0))


def test_reciprocity(pyeit_mesh_293):
    """Reference: physics. The transfer impedance is symmetric (reciprocity theorem; the
    FEM stiffness matrix is symmetric), so driving (a, b) and measuring U_n - U_m equals
    driving (n, m) and measuring U_a - U_b, for any conductivity: rel <= 1e-12."""
    pairs = [(0, 8), (2, 5), (11, 3), (7, 6)]
    drive, meas = [], []
    for i, p in enumerate(pairs):
        for q in pairs[i + 1 :]:
            drive += [p, q]
            meas += [[q], [p]]
    prot = et.Protocol(drive, meas, n_electrodes=16)
    sigma = np.random.default_rng(17).uniform(0.2, 5.0, pyeit_mesh_293.n_elems)
    v = et.ForwardModel(pyeit_mesh_293, prot).solve(sigma)
    assert rel(v[0::2], v[1::2]) <= 1e-12


def test_voltages_sum_around_the_ring(model_293):
    """Reference: Kirchhoff's voltage law. With adjacent measurements all the way round
    (including the driven pairs) the differences U_{j+1} - U_j sum to zero (1e-12)."""
    drive = [[0, 8], [3, 4]]
    meas = [[[(j + 1) % 16, j] for j in range(16)]] * 2
    prot = et.Protocol(drive, meas, n_electrodes=16)
    v = et.ForwardModel(model_293.mesh, prot).solve(1.3).reshape(2, 16)
    assert np.abs(v.sum(axis=1)).max() <= 1e-12 * np.abs(v).max()


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "bad",
    [
        pytest.param(lambda n: np.full(n, np.nan), id="nan"),
        pytest.param(lambda n: np.r_[np.ones(n - 1), np.inf], id="inf"),
        pytest.param(lambda n: np.r_[np.zeros(1), np.ones(n - 1)], id="zero"),
        pytest.param(lambda n: -np.ones(n), id="negative"),
        pytest.param(lambda n: np.ones(n - 1), id="short"),
        pytest.param(lambda n: np.ones(n + 1), id="long"),
        pytest.param(lambda n: np.ones((n, 1)), id="2-D"),
        pytest.param(lambda n: np.ones((1, n)), id="row"),
        pytest.param(lambda n: 0.0, id="scalar-zero"),
        pytest.param(lambda n: -1.0, id="scalar-negative"),
        pytest.param(lambda n: float("nan"), id="scalar-nan"),
        pytest.param(lambda n: float("inf"), id="scalar-inf"),
    ],
)
def test_bad_sigma(model_293, bad):
    """Reference: the package's rule for bad input: non-finite, non-positive
    or wrongly shaped conductivities raise ValueError naming the argument, for solve,
    jacobian and (as ``background``) dictionary."""
    s = bad(model_293.mesh.n_elements)
    raises_named(ValueError, "sigma", model_293.solve, s)
    raises_named(ValueError, "sigma", model_293.jacobian, s)
    raises_named(ValueError, "background", model_293.dictionary, s, 10.0)


def test_bad_sigma_types(model_293):
    """Complex or string conductivities raise TypeError naming the argument."""
    n = model_293.mesh.n_elements
    raises_named(TypeError, "sigma", model_293.solve, np.ones(n, dtype=complex))
    raises_named(TypeError, "sigma", model_293.solve, np.array(["1"] * n))
    raises_named(TypeError, "sigma", model_293.solve, "1.0")


def test_bad_sigmas_batch(model_293):
    n = model_293.mesh.n_elements
    raises_named(ValueError, "sigmas", model_293.solve_many, np.ones(n))
    raises_named(ValueError, "sigmas", model_293.solve_many, np.ones((2, n - 1)))
    bad = np.ones((3, n))
    bad[2, 5] = np.nan
    raises_named(ValueError, "sigmas", model_293.solve_many, bad)
    bad[2, 5] = -1.0
    with pytest.raises(ValueError, match="conductivity must be positive"):
        model_293.solve_many(bad)


@pytest.mark.parametrize("target", [0.0, -5.0, float("nan"), float("inf")])
def test_bad_target(model_293, target):
    raises_named(ValueError, "target", model_293.dictionary, 1.0, target)


def test_contact_impedance_refused_for_point_electrodes(pyeit_mesh_153):
    """Reference: the documented rule (``ForwardModel`` docstring): giving
    ``contact_impedance`` for a mesh with only point electrodes raises ValueError."""
    for z in (0.01, np.full(16, 0.01)):
        raises_named(ValueError, "contact_impedance", et.ForwardModel, pyeit_mesh_153, None, z)


def test_mixed_electrode_models_refused():
    """A mesh whose electrodes mix single nodes and node sets is refused by the model."""
    m = et.ring_disk_mesh(4, 8)
    el = [list(e) for e in m.electrodes]
    s = 1 + 3 * 4 * 3  # first node of the outer ring
    el[0] = [s + 12, s + 13]  # the boundary node at angle pi and its neighbour
    mixed = et.Mesh(m.nodes, m.elements, el)
    raises_named(ValueError, "mesh", et.ForwardModel, mixed)


def test_rust_errors_arrive_as_python_exceptions(pyeit_mesh_293):
    """Reference: the contract "no Rust panic crosses into Python". Calling the core class
    directly (bypassing the Python checks) with bad input must raise, not abort."""
    mesh = et.Mesh.from_pyeit(pyeit_mesh_293)
    core = et._core.ForwardModel(mesh, et.Protocol.opposite_adjacent(16))
    n = mesh.n_elements
    for fn in (core.solve, core.jacobian):
        raises_named(et.EitError, "sigma", fn, np.full(n, np.nan))
        raises_named(et.EitError, "sigma", fn, np.ones(n - 1))
        raises_named(et.EitError, "sigma", fn, -np.ones(n))
        with pytest.raises(TypeError):  # wrong dtype / ndim: rejected by the conversion
            fn(np.ones(n, dtype=np.int64))
        with pytest.raises(TypeError):
            fn(np.ones((n, 1)))
    raises_named(et.EitError, "sigmas", core.solve_many, np.ones((2, n - 1)))
    raises_named(et.EitError, "target", core.dictionary, np.ones(n), -1.0)
    raises_named(et.EitError, "target", core.dictionary, np.ones(n), float("nan"))
    # A factorisation that fails (subnormal conductivities: the system is numerically
    # singular) raises SingularSystemError, a subclass of EitError / ValueError.
    with pytest.raises(et.SingularSystemError):
        core.solve(np.full(n, 1e-310))
    with pytest.raises(et.SingularSystemError):
        et.ForwardModel(mesh).jacobian(1e-310)
    # The model still works afterwards.
    assert np.isfinite(core.solve(np.ones(n))).all()


@pytest.mark.parametrize(
    "make",
    [
        pytest.param(lambda n: np.r_[np.full(n - 1, 1e-300), 1e300], id="contrast-1e600"),
        pytest.param(lambda n: np.full(n, 1e-200), id="uniform-1e-200"),
    ],
)
def test_extreme_conductivity_never_returns_non_finite(pyeit_mesh_293, make):
    """Reference: the package's rule for bad input: nothing silently wrong.
    A valid (positive, finite) but extreme conductivity may overflow (dv/dsigma ~ v/sigma
    ~ 1e400 here); each function must then raise ValueError rather than return NaN or inf
    entries (``dictionary`` already does: it checks its output)."""
    fwd = et.ForwardModel(pyeit_mesh_293)
    sigma = make(pyeit_mesh_293.n_elems)
    for name, fn in (
        ("solve", lambda: fwd.solve(sigma)),
        ("jacobian", lambda: fwd.jacobian(sigma)),
        ("dictionary", lambda: fwd.dictionary(sigma, 1.0)),
    ):
        try:
            out = fn()
        except ValueError:
            continue
        bad = int((~np.isfinite(out)).sum())
        assert bad == 0, f"{name} returned {bad} non-finite values without raising"


def test_core_reads_fortran_ordered_arrays(pyeit_mesh_293):
    """Reference: the same values in C order. The core accepts any float64 array; a
    Fortran-ordered (column-major) batch of conductivities must give the same voltages as
    its C-ordered copy, not a silently transposed reading of memory."""
    mesh = et.Mesh.from_pyeit(pyeit_mesh_293)
    core = et._core.ForwardModel(mesh, et.Protocol.opposite_adjacent(16))
    sig = np.random.default_rng(18).uniform(0.5, 2.0, (3, mesh.n_elements))
    ref = core.solve_many(np.ascontiguousarray(sig))
    assert rel(core.solve_many(np.asfortranarray(sig)), ref) <= 1e-14
