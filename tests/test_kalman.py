"""The Kalman filter over element conductivities (``et.KalmanFilter``, ``et.track_kalman``).

Model (the paper's, section 3): x(t+1) = A x(t) + n_x, y(t) = J x(t) + n_y, A = (D + I)^-1 (S + I),
Sigma_x = q I, Sigma_y = r I, prior x(0|-1) = 0, P(0|-1) = q I.

Independent references:

- a textbook Kalman filter written here in numpy (predict / update with the full covariance
  every frame, no steady-state shortcut), with A built here from the element-node incidence;
- filterpy's ``KalmanFilter`` (Joseph-form covariance update). filterpy predicts before it
  updates; our prior is the *predicted* state x(0|-1) = 0, P(0|-1) = q I, so each frame is
  ``update(y_t)`` (read x(t|t)) then ``predict()``.

Tolerance 1e-9 relative per frame (max |x - x_ref| / max |x_ref|), as the issue asks: both
sides are the same exact recursion in double precision, whose rounding differs by 1e-15 to
1e-12 here (measured: 2e-15 over 60 frames, 4e-13 over 500 frames with the shortcut).
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.linalg import cho_factor, cho_solve
from threadpoolctl import threadpool_limits

import eittrack_rs as et
from eittrack_rs import _core

TOL = 1e-9


def rel_err(x: np.ndarray, ref: np.ndarray) -> float:
    """Max over frames of max |x - ref| / max |ref| (the last axis is the state)."""
    num = np.abs(x - ref).max(axis=-1)
    den = np.abs(ref).max(axis=-1)
    return float((num / den).max())


def incidence_state_matrix(mesh) -> np.ndarray:
    """A = (D + I)^-1 (S + I), S: elements sharing an edge OR a node (from the incidence)."""
    el = np.asarray(mesh.elements)
    e, n = el.shape[0], int(el.max()) + 1
    b = sp.csr_matrix((np.ones(el.size), (np.repeat(np.arange(e), 3), el.ravel())), (e, n))
    s = ((b @ b.T).toarray() > 0).astype(float)  # includes the diagonal: S + I
    return s / s.sum(axis=1, keepdims=True)


def full_recursion(y: np.ndarray, a: np.ndarray, j: np.ndarray, q: float, r: float):
    """Textbook Kalman filter, full covariance every frame. Returns x(t|t), (T, n)."""
    n, m = a.shape[0], j.shape[0]
    x = np.zeros(n)
    p = q * np.eye(n)
    out = np.empty((y.shape[0], n))
    for t, yt in enumerate(y):
        jp = j @ p
        s = jp @ j.T + r * np.eye(m)
        k = cho_solve(cho_factor(s), jp).T  # P J^T S^-1 (S and P symmetric)
        x = x + k @ (yt - j @ x)
        p = p - k @ jp  # (I - K J) P
        p = 0.5 * (p + p.T)
        out[t] = x
        x = a @ x
        p = a @ p @ a.T + q * np.eye(n)
    return out


def random_walk(mesh, steps: int, rng) -> np.ndarray:
    adj = mesh.adjacency().tolil().rows
    k = [int(rng.integers(mesh.n_elements))]
    for _ in range(steps - 1):
        k.append(int(rng.choice(adj[k[-1]] + [k[-1]])))
    return np.array(k)


def simulate(mesh, steps: int, rng, snr_db: float = 40.0) -> np.ndarray:
    """Difference frames of a conductive target (1000 vs 1) walking over the mesh's own
    elements, Gaussian noise at the given SNR on the absolute voltages."""
    fwd = et.ForwardModel(mesh)
    v0 = fwd.solve(1.0)
    v = fwd.dictionary(1.0, 1000.0)[random_walk(mesh, steps, rng)]
    std = np.sqrt(np.mean(v**2)) / 10 ** (snr_db / 20)
    return v + std * rng.standard_normal(v.shape) - v0


@pytest.fixture(scope="module", autouse=True)
def single_blas_thread():
    """The references multiply 50-200 sized matrices: BLAS threads only add overhead (and
    contend badly on a loaded machine)."""
    with threadpool_limits(1):
        yield


@pytest.fixture(scope="module")
def model():
    """The ~153-element inverse mesh, its Jacobian, A from the incidence, one filter."""
    mesh = et.disk_mesh(16, h0=0.212)
    j = et.ForwardModel(mesh).jacobian(1.0)
    a = incidence_state_matrix(mesh)
    kf = et.KalmanFilter(mesh, J=j)
    return mesh, j, a, kf


@pytest.fixture(scope="module")
def frames(model):
    mesh = model[0]
    return simulate(mesh, 500, np.random.default_rng(0))


@pytest.fixture(scope="module")
def reference(model, frames):
    """The full recursion over all 500 frames, q = r = 1."""
    _, j, a, _ = model
    return full_recursion(frames, a, j, 1.0, 1.0)


@pytest.fixture(scope="module")
def small():
    """A 54-element structured mesh for the many-filter tests (q, r scaling, bad input)."""
    mesh = et.ring_disk_mesh(3, 16)
    return mesh, et.ForwardModel(mesh).jacobian(1.0), simulate(mesh, 40, np.random.default_rng(1))


def test_state_matrix_is_the_neighbour_rule(model):
    """The package's A equals (D + I)^-1 (S + I) from the incidence, rows summing to 1, and
    is the transpose of the HMM's column-stochastic transition."""
    mesh, _, a, _ = model
    mine = _core.neighbour_state_matrix(_core.Transition.neighbour(mesh))
    np.testing.assert_allclose(mine, a, rtol=0, atol=1e-15)
    np.testing.assert_allclose(a.sum(axis=1), 1.0, atol=1e-15)
    np.testing.assert_allclose(mine, et.transition_matrix(mesh).toarray().T, atol=1e-15)


def test_matches_full_recursion(model, frames, reference):
    """60 frames on ~153 elements vs the textbook recursion: 1e-9 relative per frame."""
    mesh, j, a, kf = model
    y = frames[:60]
    x = kf.filter(y)
    ref = reference[:60]
    assert x.shape == (60, mesh.n_elements)
    assert rel_err(x, ref) <= TOL
    np.testing.assert_array_equal(kf.locate(y), np.argmax(ref, axis=1))


def test_matches_filterpy(model, frames):
    """filterpy's KalmanFilter with F = A, H = J, Q = q I, R = r I, x = 0, P = q I; update
    then predict each frame (our prior is already the prediction). 1e-9 relative."""
    kalman = pytest.importorskip("filterpy.kalman")
    mesh, j, a, kf = model
    y = frames[:60]
    n, m = mesh.n_elements, j.shape[0]
    f = kalman.KalmanFilter(dim_x=n, dim_z=m)
    f.F, f.H = a.copy(), j.copy()
    f.Q, f.R = np.eye(n), np.eye(m)
    f.x, f.P = np.zeros(n), np.eye(n)
    ref = np.empty((60, n))
    for t, yt in enumerate(y):
        f.update(yt)
        ref[t] = f.x
        f.predict()
    assert rel_err(kf.filter(y), ref) <= TOL


def test_steady_state_shortcut(model, frames, reference):
    """The gain is reused once converged (relative change <= 1e-13): over 500 frames the
    filtered states must equal the full recursion (a new gain every frame) to 1e-9 relative
    in every frame, and the argmax location must agree."""
    mesh, j, a, kf = model
    assert kf.converged_ and 1 < kf.gains_ < 500
    x = kf.filter(frames)
    ref = reference
    assert rel_err(x, ref) <= TOL
    assert rel_err(x[kf.gains_ :], ref[kf.gains_ :]) <= TOL
    np.testing.assert_array_equal(kf.locate(frames), np.argmax(ref, axis=1))


def test_batched_equals_per_sequence(model, frames):
    """(B, T, m) gives (B, T, E), each sequence as if filtered alone (1e-12 relative: the
    batched product may round differently), locate (B, T) likewise."""
    mesh, _, _, kf = model
    yb = frames[:150].reshape(3, 50, -1)
    xb = kf.filter(yb)
    assert xb.shape == (3, 50, mesh.n_elements)
    for b in range(3):
        assert rel_err(xb[b], kf.filter(yb[b])) <= 1e-12
    loc = kf.locate(yb)
    assert loc.shape == (3, 50) and loc.dtype == np.int64
    np.testing.assert_array_equal(loc, np.argmax(xb, axis=2))
    np.testing.assert_array_equal(kf.locate(yb[1]), loc[1])


def test_q_r_scaling(small):
    """With P(0|-1) = Q = q I and R = r I, scaling q and r by c scales every covariance by c
    and leaves the gains, hence the filtered mean, unchanged: only q / r matters for the
    mean. Each (q, r) is also checked against the full recursion, so that q and r are not
    just used as a ratio somewhere. The filter is linear in y."""
    mesh, j, y = small
    a = incidence_state_matrix(mesh)
    x_a = et.KalmanFilter(mesh, J=j, q=2.0, r=3.0).filter(y)
    x_b = et.KalmanFilter(mesh, J=j, q=0.02, r=0.03).filter(y)
    assert rel_err(x_a, full_recursion(y, a, j, 2.0, 3.0)) <= TOL
    assert rel_err(x_b, full_recursion(y, a, j, 0.02, 0.03)) <= TOL
    assert rel_err(x_a, x_b) <= TOL
    x_c = et.KalmanFilter(mesh, J=j, q=2.0, r=30.0).filter(y)
    assert rel_err(x_c, full_recursion(y, a, j, 2.0, 30.0)) <= TOL
    assert rel_err(x_c, x_a) > 1e-2
    kf = et.KalmanFilter(mesh, J=j)
    assert rel_err(kf.filter(-2.5 * y), -2.5 * kf.filter(y)) <= 1e-12


def test_track_kalman_is_argmax_of_filtered_state(small):
    """track_kalman = argmax of KalmanFilter.filter per frame; centers = centroids;
    insulating = argmin."""
    mesh, j, y = small
    x = et.KalmanFilter(mesh, J=j).filter(y)
    res = et.track_kalman(y, mesh, J=j)
    np.testing.assert_array_equal(res.path, np.argmax(x, axis=1))
    np.testing.assert_allclose(res.centers, mesh.centroids[res.path])
    ins = et.track_kalman(y, mesh, J=j, contrast="insulating")
    np.testing.assert_array_equal(ins.path, np.argmin(x, axis=1))


def test_single_frame(small):
    """T = 1: x(0|0) = K_0 y_0 with K_0 = q J^T (q J J^T + r I)^-1."""
    mesh, j, y = small
    x = et.KalmanFilter(mesh, J=j, q=1.0, r=1.0).filter(y[:1])
    k0 = np.linalg.solve(j @ j.T + np.eye(j.shape[0]), j).T
    assert x.shape == (1, mesh.n_elements)
    assert rel_err(x, (k0 @ y[0])[None]) <= TOL


def test_bad_input(small):
    """q, r not positive finite numbers; y with NaN / inf, wrong column count, T = 0, wrong
    dimension; J of the wrong shape: ValueError (TypeError for a non-number) naming the
    argument."""
    mesh, j, y = small
    for name in ("q", "r"):
        for bad in (0.0, -1.0, np.nan, np.inf):
            with pytest.raises(ValueError, match=name):
                et.KalmanFilter(mesh, J=j, **{name: bad})
        with pytest.raises(TypeError, match=name):
            et.KalmanFilter(mesh, J=j, **{name: "1"})
    with pytest.raises(ValueError, match="J"):
        et.KalmanFilter(mesh, J=j[:, :-1])
    bad_j = j.copy()
    bad_j[0, 0] = np.nan
    with pytest.raises(ValueError, match="J"):
        et.KalmanFilter(mesh, J=bad_j)
    kf = et.KalmanFilter(mesh, J=j)
    for bad in (np.nan, np.inf, -np.inf):
        yb = y.copy()
        yb[3, 5] = bad
        for call in (kf.filter, kf.locate):
            with pytest.raises(ValueError, match="y"):
                call(yb)
        with pytest.raises(ValueError, match="y"):
            et.track_kalman(yb, mesh, J=j)
    for shape_bad in (y[:, :-1], y[:0], y[0], y[None, None]):
        with pytest.raises(ValueError, match="y"):
            kf.filter(shape_bad)
    with pytest.raises(ValueError, match="y"):
        et.track_kalman(y[:0], mesh, J=j)
    with pytest.raises(ValueError, match="y"):
        et.track_kalman(y[:, 1:], mesh, J=j)
