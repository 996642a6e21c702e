"""Real-data layer: EIDORS layout mapping and calibration (pure Python, no compiled core).

References are independent of the package: pyEIT's forward solver and protocol for the
layout, closed-form expectations for the calibration, and the IIRC 2006 rod data (skipped
where ``../shared`` is absent).

Sign convention of the simulated EIDORS frames below: slot ``16 i + j`` is filled with
``U_{j+1} - U_j`` for +1 A into electrode ``i`` and -1 A out of ``i + 1`` (pyEIT's
``Forward.solve([i, i+1])``), which is the value of the protocol pair ``(j + 1, j)``. Filling
it with ``U_j - U_{j+1}`` instead must give exactly the negated result: the mapping only
selects and reorders.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from eittrack_rs.io import calibrate, eidors_adjacent_slots, from_eidors_layout

L = 16
N_MEAS = 208
IIRC_REL = Path("data") / "eidors" / "iirc_data_2006.mat"


def _iirc_path():
    """``../shared/data/eidors/iirc_data_2006.mat`` next to the repository, else under
    ``$EITTRACK_SHARED`` (a copy of ``shared``); None if absent. Same logic as
    tests/test_real_tracking.py."""
    candidates = [Path(__file__).resolve().parents[2] / "shared" / IIRC_REL]
    if os.environ.get("EITTRACK_SHARED"):
        candidates.append(Path(os.environ["EITTRACK_SHARED"]) / IIRC_REL)
    return next((p for p in candidates if p.is_file()), None)


IIRC = _iirc_path()


# --------------------------------------------------------------------------- pyEIT model


@pytest.fixture(scope="module")
def pyeit_model():
    """pyEIT mesh, adjacent protocol, and an off-centre anomaly (breaks rotational symmetry)."""
    pm = pytest.importorskip("pyeit.mesh")
    protocol = pytest.importorskip("pyeit.eit.protocol")
    fem = pytest.importorskip("pyeit.eit.fem")
    mesh = pm.create(L, h0=0.1)
    tri = mesh.node[mesh.element][:, :, :2].mean(axis=1)
    perm = np.ones(mesh.n_elems)
    perm[np.hypot(tri[:, 0] - 0.45, tri[:, 1] - 0.2) < 0.25] = 0.2
    perm[np.hypot(tri[:, 0] + 0.3, tri[:, 1] + 0.4) < 0.2] = 3.0
    prot = protocol.create(L, dist_exc=1, step_meas=1, parser_meas="std")
    return mesh, prot, perm, fem


def _eidors_frame(mesh, perm, fem, sign=+1.0):
    """256-slot EIDORS layout from pyEIT node potentials: slot 16 i + j = sign (U_{j+1} - U_j)."""
    fwd = fem.Forward(mesh)
    fwd.assemble_pde(perm)
    x = np.empty(L * L)
    for i in range(L):
        u = np.real(fwd.solve(np.array([i, (i + 1) % L])))[mesh.el_pos]
        for j in range(L):
            x[L * i + j] = sign * (u[(j + 1) % L] - u[j])
    return x


@pytest.fixture(scope="module")
def simulated(pyeit_model):
    mesh, prot, perm, fem = pyeit_model
    x = _eidors_frame(mesh, perm, fem)
    v_ref = np.real(fem.EITForward(mesh, prot).solve_eit(perm))
    return x, v_ref


# --------------------------------------------------------------------------- layout


def test_pyeit_adjacent_protocol_is_our_order(pyeit_model):
    _, prot, _, _ = pyeit_model
    assert prot.ex_mat.tolist() == [[i, (i + 1) % L] for i in range(L)]
    assert prot.meas_mat.shape == (L, L - 3, 2)
    assert prot.n_meas_tot == N_MEAS
    assert int(prot.keep_ba.sum()) == N_MEAS
    for i, pairs in enumerate(prot.meas_mat):
        driven = {i, (i + 1) % L}
        expected = [
            [(j + 1) % L, j] for j in range(L) if j not in driven and (j + 1) % L not in driven
        ]
        assert pairs.tolist() == expected
        assert all(not ({int(n), int(m)} & driven) for n, m in pairs)


def test_slots_match_pyeit_keep_mask(pyeit_model):
    _, prot, _, _ = pyeit_model
    slots = eidors_adjacent_slots(L)
    assert slots.shape == (N_MEAS,)
    assert slots.dtype == np.int64
    np.testing.assert_array_equal(slots, np.flatnonzero(prot.keep_ba))


def test_labels_decode_to_protocol_pairs(pyeit_model):
    """Non-physical labels: detects a transposed layout, which reciprocity would hide."""
    _, prot, _, _ = pyeit_model
    i, j = np.divmod(np.arange(L * L), L)
    x = 1000.0 * i + j
    out = from_eidors_layout(x)
    drive, meas = np.divmod(out.astype(int), 1000)
    rows = np.repeat(np.arange(L), L - 3)
    np.testing.assert_array_equal(drive, prot.ex_mat[rows, 0])
    pairs = prot.meas_mat.reshape(-1, 2)
    np.testing.assert_array_equal(meas, pairs[:, 1])  # m = j
    np.testing.assert_array_equal((meas + 1) % L, pairs[:, 0])  # n = j + 1


def test_layout_matches_pyeit_forward(simulated):
    x, v_ref = simulated
    assert v_ref.shape == (N_MEAS,)
    out = from_eidors_layout(x)
    assert out.shape == (N_MEAS,)
    np.testing.assert_allclose(out, v_ref, rtol=1e-10, atol=1e-12 * np.abs(v_ref).max())


def test_layout_never_flips_signs(pyeit_model, simulated):
    mesh, _, perm, fem = pyeit_model
    _, v_ref = simulated
    x_neg = _eidors_frame(mesh, perm, fem, sign=-1.0)  # U_j - U_{j+1}
    np.testing.assert_allclose(
        from_eidors_layout(x_neg), -v_ref, rtol=1e-10, atol=1e-12 * np.abs(v_ref).max()
    )


def test_layout_shapes(simulated):
    x, v_ref = simulated
    rng = np.random.default_rng(0)
    T = 5
    scale = 1.0 + 0.1 * rng.standard_normal(T)
    frames = scale[:, None] * x[None, :]  # (T, 256)
    expected = scale[:, None] * v_ref[None, :]
    tol = {"rtol": 1e-10, "atol": 1e-11 * np.abs(v_ref).max()}

    out_t_first = from_eidors_layout(frames)
    assert out_t_first.shape == (T, N_MEAS)
    np.testing.assert_allclose(out_t_first, expected, **tol)

    out_eidors = from_eidors_layout(frames.T)  # (256, T): EIDORS storage
    assert out_eidors.shape == (T, N_MEAS)
    np.testing.assert_array_equal(out_eidors, out_t_first)

    one = from_eidors_layout(x[:, None])  # (256, 1): one frame, as v_reference is stored
    assert one.shape == (1, N_MEAS)
    np.testing.assert_allclose(one[0], v_ref, **tol)


def test_layout_square_is_slots_by_frames(simulated):
    x, _ = simulated
    rng = np.random.default_rng(1)
    scale = 1.0 + 0.1 * rng.standard_normal(L * L)
    square = x[:, None] * scale[None, :]  # column t is frame t (EIDORS storage)
    out = from_eidors_layout(square)
    assert out.shape == (L * L, N_MEAS)
    for t in (0, 7, 255):
        np.testing.assert_array_equal(out[t], from_eidors_layout(square[:, t]))
    assert not np.allclose(out, from_eidors_layout(np.ascontiguousarray(square.T)))


def test_layout_complex_and_dtype(simulated):
    x, _ = simulated
    z = (x * (1.0 + 0.25j)).astype(np.complex64)
    out = from_eidors_layout(z)
    assert out.dtype == np.complex64
    np.testing.assert_array_equal(out, z[eidors_adjacent_slots(L)])
    ints = from_eidors_layout(np.arange(L * L))
    assert ints.dtype == np.float64


def test_layout_other_electrode_count():
    out = from_eidors_layout(np.arange(64.0), n_electrodes=8)
    assert out.shape == (8 * 5,)
    # drive 0 (electrodes 0, 1): keeps j = 2..6, i.e. pairs (3,2) .. (7,6)
    np.testing.assert_array_equal(out[:5], [2, 3, 4, 5, 6])
    # drive 7 (electrodes 7, 0): keeps j = 1..5
    np.testing.assert_array_equal(out[-5:], [57, 58, 59, 60, 61])


@pytest.mark.parametrize(
    "bad",
    [np.zeros(255), np.zeros((3, 100)), np.zeros((208, 4)), np.zeros((2, 256, 2))],
    ids=["1d-255", "2d-no-256-axis", "already-mapped", "3d"],
)
def test_layout_bad_shapes(bad):
    with pytest.raises(ValueError, match="x"):
        from_eidors_layout(bad)


@pytest.mark.parametrize("value", [np.nan, np.inf, complex(np.nan, 0.0)])
def test_layout_non_finite(value):
    x = np.ones((L * L, 3), dtype=complex if isinstance(value, complex) else float)
    x[19, 1] = value  # slot 19: stimulation 1, measurement 3 (kept)
    with pytest.raises(ValueError, match=r"x.*finite.*frame 1, slot 19"):
        from_eidors_layout(x)
    x[19, 1] = 1.0
    x[17, 1] = value  # slot 17: stimulation 1, measurement 1 touches driven electrodes
    assert np.isfinite(from_eidors_layout(x)).all()


def test_layout_bad_types():
    with pytest.raises(ValueError, match="frame"):
        from_eidors_layout(np.zeros((L * L, 0)))
    with pytest.raises(TypeError, match="x"):
        from_eidors_layout(np.array(["a"] * (L * L)))
    with pytest.raises(TypeError, match="n_electrodes"):
        from_eidors_layout(np.zeros(256), n_electrodes=16.0)
    with pytest.raises(ValueError, match="n_electrodes"):
        from_eidors_layout(np.zeros(9), n_electrodes=3)


# --------------------------------------------------------------------------- calibrate


class FakeModel:
    """Duck-typed forward model: .solve(sigma) returns fixed voltages, records sigma."""

    def __init__(self, v0):
        self.v0 = np.asarray(v0, dtype=float)
        self.calls = []

    def solve(self, sigma):
        self.calls.append(sigma)
        return self.v0.copy()


class _Protocol:
    def __init__(self, n_meas):
        self.n_meas = n_meas


class FakeModelWithProtocol(FakeModel):
    def __init__(self, v0, n_meas):
        super().__init__(v0)
        self.protocol = _Protocol(n_meas)


def _v0(n=12, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(0.5, 2.0, n) * rng.choice([-1.0, 1.0], n)


def test_calibrate_reference_frame_gives_exact_zeros():
    v0 = _v0()
    rng = np.random.default_rng(3)
    ref = rng.uniform(1e2, 1e4, v0.size) * rng.choice([-1.0, 1.0], v0.size)
    y = calibrate(np.tile(ref, (4, 1)), ref, FakeModel(v0))
    assert y.shape == (4, v0.size)
    assert y.dtype == np.float64
    assert np.all(y == 0.0)


def test_calibrate_formula_and_sigma0():
    v0 = _v0()
    rng = np.random.default_rng(4)
    ref = rng.uniform(1.0, 3.0, v0.size) * rng.choice([-1.0, 1.0], v0.size)
    frames = ref * (1.0 + 0.05 * rng.standard_normal((6, v0.size)))
    model = FakeModel(v0)
    y = calibrate(frames, ref, model, sigma0=2.5)
    np.testing.assert_allclose(y, v0 * (frames - ref) / ref, rtol=1e-14)
    assert model.calls == [2.5]
    y1 = calibrate(frames[2], ref, model)  # one frame in, one frame out
    assert y1.shape == (v0.size,)
    np.testing.assert_allclose(y1, y[2], rtol=1e-14)
    assert model.calls[-1] == 1.0


def test_calibrate_absorbs_per_channel_gain_and_sign():
    """Measured = gain_k * model voltage: calibration recovers the model's difference data."""
    v0 = _v0(seed=5)
    rng = np.random.default_rng(6)
    dv = 0.01 * rng.standard_normal((5, v0.size))
    gain = rng.uniform(1e3, 5e4, v0.size) * rng.choice([-1.0, 1.0], v0.size)
    y = calibrate(gain * (v0 + dv), gain * v0, FakeModel(v0))
    np.testing.assert_allclose(y, dv, rtol=1e-9, atol=1e-15)
    # a (1, n_meas) reference, as from_eidors_layout returns for a (256, 1) column
    y_row = calibrate(gain * (v0 + dv), (gain * v0)[None, :], FakeModel(v0))
    np.testing.assert_array_equal(y_row, y)


def test_calibrate_complex_real_vs_abs():
    v0 = _v0(seed=7)
    rng = np.random.default_rng(8)
    n = v0.size
    mag_r = rng.uniform(1.0, 2.0, n)
    phase_r = rng.uniform(-0.3, 0.3, n) + np.pi * (rng.random(n) < 0.5)
    ref = mag_r * np.exp(1j * phase_r)
    frames = (
        ref
        * (1.0 + 0.1 * rng.standard_normal((3, n)))
        * np.exp(1j * 0.2 * rng.standard_normal((3, n)))
    )
    y_real = calibrate(frames, ref, FakeModel(v0), part="real")
    y_abs = calibrate(frames, ref, FakeModel(v0), part="abs")
    np.testing.assert_allclose(y_real, v0 * (frames.real - ref.real) / ref.real, rtol=1e-12)
    np.testing.assert_allclose(y_abs, v0 * (np.abs(frames) - np.abs(ref)) / np.abs(ref), rtol=1e-12)
    assert y_real.dtype == y_abs.dtype == np.float64
    assert not np.allclose(y_real, y_abs)
    # the default is "real"
    np.testing.assert_array_equal(calibrate(frames, ref, FakeModel(v0)), y_real)
    # magnitudes ignore a per-channel phase rotation of the instrument
    rot = np.exp(1j * rng.uniform(-np.pi, np.pi, n))
    np.testing.assert_allclose(
        calibrate(frames * rot, ref * rot, FakeModel(v0), part="abs"), y_abs, rtol=1e-10
    )


@pytest.mark.parametrize("value", [0.0, np.nan, np.inf, -np.inf, 1e-15])
def test_calibrate_bad_reference_names_channel(value):
    v0 = _v0()
    ref = np.linspace(1.0, 2.0, v0.size)
    ref[5] = value
    with pytest.raises(ValueError, match=r"reference.*channel 5"):
        calibrate(np.tile(np.linspace(1.0, 2.0, v0.size), (2, 1)), ref, FakeModel(v0))


def test_calibrate_complex_reference_zero_real_part():
    v0 = _v0()
    ref = np.linspace(1.0, 2.0, v0.size).astype(complex)
    ref[3] = 1j  # real part zero, magnitude 1
    frames = np.tile(ref, (2, 1))
    with pytest.raises(ValueError, match="channel 3"):
        calibrate(frames, ref, FakeModel(v0), part="real")
    assert np.all(calibrate(frames, ref, FakeModel(v0), part="abs") == 0.0)


def test_calibrate_validation():
    v0 = _v0()
    n = v0.size
    ref = np.linspace(1.0, 2.0, n)
    frames = np.tile(ref, (3, 1))
    model = FakeModel(v0)
    with pytest.raises(ValueError, match="part"):
        calibrate(frames, ref, model, part="imag")
    with pytest.raises(ValueError, match="reference"):
        calibrate(frames, ref[:-1], model)
    with pytest.raises(ValueError, match="frames"):
        calibrate(frames[None], ref, model)
    with pytest.raises(ValueError, match="frames"):
        calibrate(frames[:, :-1], ref[:-1], model)  # model gives n voltages
    with pytest.raises(ValueError, match="frames"):
        calibrate(frames, ref, FakeModelWithProtocol(v0, n + 1))  # protocol disagrees
    bad = frames.copy()
    bad[1, 2] = np.nan
    with pytest.raises(ValueError, match=r"frames.*finite"):
        calibrate(bad, ref, model)
    bad_imag = frames.astype(complex)
    bad_imag[0, 1] = complex(1.0, np.nan)  # ignored by part="real", but still bad data
    with pytest.raises(ValueError, match=r"frames.*finite"):
        calibrate(bad_imag, ref, model)
    with pytest.raises(TypeError, match="forward_model"):
        calibrate(frames, ref, object())
    with pytest.raises(ValueError, match="sigma0"):
        calibrate(frames, ref, model, sigma0=-1.0)
    nan_model = FakeModel(np.where(np.arange(n) == 4, np.nan, v0))
    with pytest.raises(ValueError, match="finite"):
        calibrate(frames, ref, nan_model)
    # consistent protocol declaration is fine
    y = calibrate(frames, ref, FakeModelWithProtocol(v0, n))
    assert np.all(y == 0.0)


# --------------------------------------------------------------------------- IIRC rod data


@pytest.fixture(scope="module")
def pyeit_jac():
    """pyEIT model on a unit disk: v0 (208,) and the true-sign Jacobian J = -compute_jac."""
    pm = pytest.importorskip("pyeit.mesh")
    protocol = pytest.importorskip("pyeit.eit.protocol")
    fem = pytest.importorskip("pyeit.eit.fem")
    mesh = pm.create(L, h0=0.1)
    fwd = fem.EITForward(mesh, protocol.create(L, dist_exc=1, step_meas=1, parser_meas="std"))
    ones = np.ones(mesh.n_elems)
    jac, _ = fwd.compute_jac(ones)
    v0 = np.real(fwd.solve_eit(ones))  # absolute voltages at sigma = 1
    tri = mesh.node[mesh.element][:, :, :2].mean(axis=1)
    return v0, -np.real(jac), tri


@pytest.mark.skipif(
    IIRC is None,
    reason="IIRC rod data absent: neither ../shared/data/eidors/iirc_data_2006.mat (next to "
    "the repository) nor $EITTRACK_SHARED/data/eidors/iirc_data_2006.mat exists",
)
@pytest.mark.parametrize("part", ["real", "abs"])
def test_iirc_rod_rotates(pyeit_jac, part):
    """One-step JAC on the calibrated IIRC data: the insulating rod turns ~2.8 times.

    pyEIT numbers its electrodes clockwise from (-1, 0); with the file's electrode i placed on
    pyEIT's electrode i, the rod's angle decreases (it moves towards increasing electrode
    index). A missing sign flip (no per-channel calibration) breaks the monotonicity.
    """
    sio = pytest.importorskip("scipy.io")
    v0, J, tri = pyeit_jac
    data = sio.loadmat(IIRC)
    ref = from_eidors_layout(data["v_reference"])
    frames = from_eidors_layout(data["v_rotate"])
    assert ref.shape == (1, N_MEAS)
    assert frames.shape == (100, N_MEAS)
    y = calibrate(frames, ref, FakeModel(v0), part=part)

    jtj = J.T @ J
    H = np.linalg.solve(jtj + 0.01 * np.diag(np.sqrt(np.diag(jtj))), J.T)
    where = tri[np.argmin(H @ y.T, axis=0)]  # insulating target: most negative change
    angle = np.unwrap(np.arctan2(where[:, 1], where[:, 0]))
    radius = np.hypot(where[:, 0], where[:, 1])
    steps = np.diff(angle)
    turns = (angle[-1] - angle[0]) / (2 * np.pi)

    assert np.mean(steps <= 0.01) >= 0.98  # never steps backwards (clockwise here)
    assert -3.0 <= turns <= -2.6
    assert radius.std() <= 0.06
    assert 0.3 <= radius.mean() <= 0.6
