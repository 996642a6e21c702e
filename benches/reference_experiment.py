"""Two independent reference implementations of the paper's experiment (section 4).

Used by the Python end-to-end benchmark to time eittrack_rs against, and to sanity-check
its numbers. Nothing here imports eittrack_rs.

* ``run_pyeit_reference``: what a pyEIT user would write: ``EITForward.solve_eit`` per
  frame, pyEIT's ``JAC`` solver (kotre, p=0.5), a numpy Kalman filter with the full
  covariance update every frame, hmmlearn's Viterbi.
* ``run_numpy_reference``: vectorised numpy with its own P1 FEM: a dictionary of
  forward voltages (target in each forward element, by a rank-3 Woodbury update of the
  empty-surface inverse), its own adjoint Jacobian, all frames of a repetition batched,
  Kalman gains computed once (the covariance recursion does not depend on the data) and
  a log-space Viterbi over padded neighbour lists.

Conventions (the package's, as in the README): forward mesh
``pyeit.mesh.create(16, h0=0.15)``, inverse mesh ``h0=0.212``, each built right after
``np.random.seed(seed_mesh)``; protocol
``create(16, dist_exc=8, step_meas=1, parser_meas="std")`` (192 rows); background 1,
target one forward element at 1000; J = dv/dsigma = -(pyEIT's compute_jac).
Kalman: x(0|-1) = 0, P(0|-1) = q I, update with y(0) first, then predict
x(t+1|t) = A x(t|t), P(t+1|t) = A P(t|t) A^T + q I. HMM emission: (H y)_+ normalised to
sum 1, entries floored at ``floor``, divided by pi; a frame with no positive entry is
uniform (log E = 0); Viterbi from prior pi; ties go to the lowest index in both versions.

RNG layout, shared by both (so both see the same trajectories and noise):
``rng = np.random.default_rng([seed, rep])``; start = rng.integers(E_fwd); then
u = rng.random(T - 1) and step t goes to ``sorted_neighbours[cur][floor(u[t-1]*deg)]``;
then for each SNR in order z = rng.standard_normal((T, n_meas)),
v_noisy = v + rms(v_t) / 10**(snr/20) * z_t, y = v_noisy - v0.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

SNRS = (100.0, 80.0, 60.0, 40.0, 20.0)
DEFAULT_LAM = 1e-2
FLOOR = 1e-12
H0_FWD, H0_INV = 0.15, 0.212
BACKGROUND, TARGET = 1.0, 1000.0
METHODS = ("jac", "kf", "hmm")


def _setup_pyeit(seed_mesh):
    import pyeit.mesh as pmesh
    from pyeit.eit import protocol

    np.random.seed(seed_mesh)  # noqa: NPY002 (distmesh uses the global state)
    mesh_f = pmesh.create(16, h0=H0_FWD)
    np.random.seed(seed_mesh)  # noqa: NPY002 (distmesh uses the global state)
    mesh_i = pmesh.create(16, h0=H0_INV)
    proto = protocol.create(16, dist_exc=8, step_meas=1, parser_meas="std")
    return mesh_f, mesh_i, proto


def _random_walk(rng, neighbours, n_frames):
    """Shared RNG layout; ``neighbours[e]`` is the sorted array of e's neighbours."""
    path = np.empty(n_frames, dtype=np.int64)
    path[0] = rng.integers(len(neighbours))
    u = rng.random(n_frames - 1)
    for t in range(1, n_frames):
        nb = neighbours[path[t - 1]]
        path[t] = nb[int(u[t - 1] * len(nb))]
    return path


def _reps(n_reps, progress, desc):
    if not progress:
        return range(n_reps)
    from tqdm import tqdm

    return tqdm(range(n_reps), desc=desc)


def _noise(rng, v, snr):
    z = rng.standard_normal(v.shape)
    std = np.sqrt(np.mean(v**2, axis=1)) / 10 ** (snr / 20)
    return v + std[:, None] * z


# --------------------------------------------------------------------------- pyEIT


def _neighbours_loop(element):
    """Adjacency by sets: elements sharing at least one node (edge OR node)."""
    by_node = {}
    for e, tri in enumerate(element):
        for n in tri:
            by_node.setdefault(int(n), set()).add(e)
    out = []
    for e, tri in enumerate(element):
        nb = set().union(*(by_node[int(n)] for n in tri)) - {e}
        out.append(np.array(sorted(nb), dtype=np.int64))
    return out


def run_pyeit_reference(
    n_reps,
    n_frames,
    snrs=SNRS,
    lam=DEFAULT_LAM,
    seed=0,
    methods=METHODS,
    progress=False,
    *,
    seed_mesh=0,
    q=1.0,
    r=1.0,
    floor=FLOOR,
):
    """Straightforward pyEIT + numpy + hmmlearn version. Returns {(method, snr): MAEs}."""
    from hmmlearn.base import BaseHMM
    from pyeit.eit.fem import EITForward
    from pyeit.eit.jac import JAC

    class LogEmissionHMM(BaseHMM):
        """hmmlearn HMM whose 'observations' are the log-emissions themselves."""

        def _check(self):
            pass

        def _compute_log_likelihood(self, X):
            return X

    mesh_f, mesh_i, proto = _setup_pyeit(seed_mesh)
    fwd = EITForward(mesh_f, proto)
    v0 = fwd.solve_eit(np.full(mesh_f.n_elems, BACKGROUND))
    solver = JAC(mesh_i, proto)
    solver.setup(p=0.5, lamb=lam, method="kotre", perm=np.full(mesh_i.n_elems, 1.0))
    J = -solver.J  # pyEIT's Jacobian is -dv/dsigma
    nb_f = _neighbours_loop(mesh_f.element)
    nb_i = _neighbours_loop(mesh_i.element)
    m = mesh_i.n_elems
    S = np.zeros((m, m))
    for i, nb in enumerate(nb_i):
        S[i, nb] = 1.0
    deg = S.sum(axis=0)
    A = (S + np.eye(m)) / (deg + 1)[:, None]  # (D + I)^-1 (S + I)
    P = (S + np.eye(m)) / (deg + 1)[None, :]  # P[i, j] = P(next=i | now=j)
    pi = (deg + 1) / np.sum(deg + 1)
    hmm = LogEmissionHMM(n_components=m)
    hmm.startprob_ = pi
    hmm.transmat_ = P.T  # hmmlearn: transmat_[j, i] = P(next=i | now=j)
    c_f = mesh_f.elem_centers[:, :2]
    c_i = mesh_i.elem_centers[:, :2]

    out = {(meth, s): np.empty(n_reps) for meth in methods for s in snrs}
    for rep in _reps(n_reps, progress, "pyeit reference"):
        rng = np.random.default_rng([seed, rep])
        path = _random_walk(rng, nb_f, n_frames)
        assert all(path[t] in nb_f[path[t - 1]] for t in range(1, n_frames))
        v = np.empty((n_frames, v0.size))
        for t in range(n_frames):
            perm = np.full(mesh_f.n_elems, BACKGROUND)
            perm[path[t]] = TARGET
            v[t] = fwd.solve_eit(perm)
        for s in snrs:
            v_noisy = _noise(rng, v, s)
            xhat = np.array([solver.solve(v_noisy[t], v0) for t in range(n_frames)])
            est = {}
            if "jac" in methods:
                est["jac"] = np.argmax(xhat, axis=1)
            if "kf" in methods:
                x, cov = np.zeros(m), q * np.eye(m)
                est["kf"] = np.empty(n_frames, dtype=np.int64)
                for t in range(n_frames):
                    if t > 0:
                        x = A @ x
                        cov = A @ cov @ A.T + q * np.eye(m)
                    innov_cov = J @ cov @ J.T + r * np.eye(J.shape[0])
                    gain = np.linalg.solve(innov_cov, J @ cov).T
                    x = x + gain @ (v_noisy[t] - v0 - J @ x)
                    cov = (np.eye(m) - gain @ J) @ cov
                    est["kf"][t] = np.argmax(x)
            if "hmm" in methods:
                log_e = np.zeros((n_frames, m))
                for t in range(n_frames):
                    xp = np.maximum(xhat[t], 0.0)
                    if xp.sum() > 0:
                        log_e[t] = np.log(np.maximum(xp / xp.sum(), floor) / pi)
                est["hmm"] = hmm.decode(log_e, algorithm="viterbi")[1]
            for meth in methods:
                err = np.linalg.norm(c_f[path] - c_i[est[meth]], axis=1)
                out[(meth, s)][rep] = err.mean()
    return out


# --------------------------------------------------------------------------- numpy

_CACHE = {}


def _fem_model(mesh, proto):
    """Own P1 FEM: K0^-1 (grounded like pyEIT), element matrices, excitation fields."""
    node, tri = mesh.node[:, :2], mesh.element
    n, ref = mesh.n_nodes, mesh.ref_node
    s = node[tri[:, [2, 0, 1]]] - node[tri[:, [1, 2, 0]]]  # edge vectors (E, 3, 2)
    area = 0.5 * np.abs(s[:, 0, 0] * s[:, 1, 1] - s[:, 0, 1] * s[:, 1, 0])
    ke = np.einsum("eak,ebk->eab", s, s) / (4 * area)[:, None, None]
    K = np.zeros((n, n))
    np.add.at(K, (tri[:, :, None], tri[:, None, :]), ke)
    K[ref, :] = K[:, ref] = 0.0
    K[ref, ref] = 1.0
    G = np.linalg.inv(K)
    ex = proto.ex_mat
    B = np.zeros((n, len(ex)))
    B[mesh.el_pos[ex[:, 0]], np.arange(len(ex))] = 1.0
    B[mesh.el_pos[ex[:, 1]], np.arange(len(ex))] = -1.0
    U0 = G @ B  # (n, n_exc) empty-surface potentials
    keep = (tri != ref).astype(float)  # pyEIT drops the ground row/column
    ke_g = ke * keep[:, :, None] * keep[:, None, :]
    return G, U0, ke, ke_g, tri


def _measure(u_el, proto):
    """u_el (..., n_el, n_exc) electrode potentials -> (..., n_exc * n_meas_per_exc)."""
    mm = proto.meas_mat  # (n_exc, n_meas, 2) pairs (n, m): v = u[n] - u[m]
    k = np.arange(mm.shape[0])[:, None]
    return (u_el[..., mm[:, :, 0], k] - u_el[..., mm[:, :, 1], k]).reshape(*u_el.shape[:-2], -1)


def _numpy_model(seed_mesh):
    if seed_mesh in _CACHE:
        return _CACHE[seed_mesh]
    mesh_f, mesh_i, proto = _setup_pyeit(seed_mesh)
    el_f, el_i = mesh_f.el_pos, mesh_i.el_pos
    # dictionary on the forward mesh: Woodbury update of K0^-1 for each element
    G, U0, _, ke_g, tri = _fem_model(mesh_f, proto)
    v0 = _measure(U0[el_f], proto)
    C = (TARGET - BACKGROUND) * ke_g  # (E, 3, 3) conductivity change, rank <= 2
    Gtt = G[tri[:, :, None], tri[:, None, :]]  # (E, 3, 3)
    X = np.linalg.solve(np.eye(3) + C @ Gtt, C @ U0[tri])  # (E, 3, n_exc)
    u_el = U0[el_f][None] - np.einsum("lea,eai->eli", G[el_f][:, tri], X)
    dictionary = _measure(u_el, proto)  # (E_f, n_meas)
    # adjoint Jacobian on the inverse mesh: dU/dsigma_e = -G ke_e U0
    G, U0, ke, _, tri = _fem_model(mesh_i, proto)
    Z = np.einsum("lea,eab,ebi->eli", G[el_i][:, tri], ke, U0[tri])
    J = -_measure(Z, proto).T  # (n_meas, E_i)

    def adjacency(mesh):  # node incidence (E, N); S = share >= 1 node, no diagonal
        inc = np.zeros((mesh.n_elems, mesh.n_nodes))
        inc[np.arange(mesh.n_elems)[:, None], mesh.element] = 1.0
        return ((inc @ inc.T) > 0) & ~np.eye(mesh.n_elems, dtype=bool)

    S_f = adjacency(mesh_f)
    model = {"dictionary": dictionary, "v0": v0, "J": J, "S_f": S_f}
    model["S_i"] = adjacency(mesh_i)
    model["nb_f"] = [np.flatnonzero(row) for row in S_f]
    model["c_f"] = mesh_f.node[mesh_f.element][:, :, :2].mean(axis=1)
    model["c_i"] = mesh_i.node[mesh_i.element][:, :, :2].mean(axis=1)
    _CACHE[seed_mesh] = model
    return model


def _kalman_gains(J, A, q, r, n_frames, rtol=1e-14):
    """K_t for t = 0.. until K_t converges; K_t = gains[min(t, len - 1)]."""
    m = A.shape[0]
    cov, gains = q * np.eye(m), []
    for t in range(n_frames):
        if t > 0:
            cov = A @ cov @ A.T + q * np.eye(m)
        gain = np.linalg.solve(J @ cov @ J.T + r * np.eye(J.shape[0]), J @ cov).T
        cov = (np.eye(m) - gain @ J) @ cov
        if gains and np.max(np.abs(gain - gains[-1])) <= rtol * np.max(np.abs(gain)):
            break
        gains.append(gain)
    return np.array(gains)


def _viterbi_batch(log_e, nbr, log_pn, log_prior):
    """log_e (B, T, M); nbr (M, K) padded predecessor lists, log_pn their log P(i|j)."""
    n_b, n_t, m = log_e.shape
    back = np.empty((n_t, n_b, m), dtype=np.int64)
    delta = log_prior[None, :] + log_e[:, 0]
    rows = np.arange(n_b)[:, None]
    for t in range(1, n_t):
        cand = delta[:, nbr] + log_pn[None]  # (B, M, K)
        k = np.argmax(cand, axis=2)
        back[t] = nbr[np.arange(m)[None, :], k]
        delta = cand[rows, np.arange(m)[None, :], k] + log_e[:, t]
    path = np.empty((n_b, n_t), dtype=np.int64)
    path[:, -1] = np.argmax(delta, axis=1)
    for t in range(n_t - 1, 0, -1):
        path[:, t - 1] = back[t, np.arange(n_b), path[:, t]]
    return path


def run_numpy_reference(
    n_reps,
    n_frames,
    snrs=SNRS,
    lam=DEFAULT_LAM,
    seed=0,
    methods=METHODS,
    progress=False,
    *,
    seed_mesh=0,
    q=1.0,
    r=1.0,
    floor=FLOOR,
):
    """Vectorised numpy version (own FEM). Returns {(method, snr): MAEs}."""
    md = _numpy_model(seed_mesh)
    J, S = md["J"], md["S_i"]
    m = J.shape[1]
    jtj = J.T @ J
    H = np.linalg.solve(jtj + lam * np.diag(np.diag(jtj) ** 0.5), J.T)
    deg = S.sum(axis=0)
    A = (S + np.eye(m)) / (deg + 1)[:, None]
    pi = (deg + 1) / np.sum(deg + 1)
    # predecessors j of i (S symmetric), self included, sorted; padding has log P -inf
    preds = [np.flatnonzero(S[:, i] | (np.arange(m) == i)) for i in range(m)]
    npred = np.array([len(p) for p in preds])
    nbr = np.array([np.pad(p, (0, npred.max() - len(p)), mode="edge") for p in preds])
    valid = np.arange(npred.max())[None, :] < npred[:, None]
    log_pn = np.where(valid, np.log(1.0 / (deg[nbr] + 1)), -np.inf)
    if "kf" in methods:
        gains = _kalman_gains(J, A, q, r, n_frames)
        n_g = len(gains)
        # x(t|t) = (I - K_t J) A x(t-1|t-1) + K_t y_t
        FA = (np.eye(m)[None] - gains @ J) @ A  # (n_g, M, M)
    c_f, c_i, nb_f = md["c_f"], md["c_i"], md["nb_f"]
    snr_list = list(snrs)
    out = {(meth, s): np.empty(n_reps) for meth in methods for s in snr_list}
    for rep in _reps(n_reps, progress, "numpy reference"):
        rng = np.random.default_rng([seed, rep])
        path = _random_walk(rng, nb_f, n_frames)
        assert md["S_f"][path[:-1], path[1:]].all()
        v = md["dictionary"][path]
        Y = np.stack([_noise(rng, v, s) for s in snr_list]) - md["v0"]  # (B, T, n_meas)
        xhat = Y @ H.T  # (B, T, M)
        est = {}
        if "jac" in methods:
            est["jac"] = np.argmax(xhat, axis=2)
        if "kf" in methods:
            ky = np.empty(Y.shape[:2] + (m,))
            n0 = min(n_g, n_frames)
            ky[:, :n0] = np.einsum("tmn,btn->btm", gains[:n0], Y[:, :n0])
            ky[:, n0:] = Y[:, n0:] @ gains[-1].T
            x = ky[:, 0].T  # (M, B)
            kf = np.empty((len(snr_list), n_frames), dtype=np.int64)
            kf[:, 0] = np.argmax(x, axis=0)
            for t in range(1, n_frames):
                x = FA[min(t, n_g - 1)] @ x + ky[:, t].T
                kf[:, t] = np.argmax(x, axis=0)
            est["kf"] = kf
        if "hmm" in methods:
            xp = np.maximum(xhat, 0.0)
            tot = xp.sum(axis=2, keepdims=True)
            with np.errstate(divide="ignore", invalid="ignore"):
                log_e = np.log(np.maximum(xp / tot, floor) / pi)
            log_e = np.where(tot > 0, log_e, 0.0)
            est["hmm"] = _viterbi_batch(log_e, nbr, log_pn, np.log(pi))
        for meth in methods:
            err = np.linalg.norm(c_f[path][None] - c_i[est[meth]], axis=2).mean(axis=1)
            for b, s in enumerate(snr_list):
                out[(meth, s)][rep] = err[b]
    return out


# --------------------------------------------------------------------------- CLI


def _table(res, methods, snrs):
    lines = ["snr_db " + " ".join(f"{m:>10}" for m in methods)]
    for s in snrs:
        lines.append(f"{s:6g} " + " ".join(f"{res[(m, s)].mean():10.5f}" for m in methods))
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--snr", type=float, nargs="+", default=list(SNRS))
    ap.add_argument("--lam", type=float, default=DEFAULT_LAM)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    ap.add_argument("--which", choices=("pyeit", "numpy", "both"), default="both")
    ap.add_argument("--progress", action="store_true")
    ap.add_argument("--blas-threads", type=int, default=1, help="0: BLAS default")
    a = ap.parse_args(argv)
    if a.blas_threads > 0:  # oversubscribed BLAS threads make these small products crawl
        from threadpoolctl import threadpool_limits

        threadpool_limits(a.blas_threads)
    runs = {"pyeit": run_pyeit_reference, "numpy": run_numpy_reference}
    names = list(runs) if a.which == "both" else [a.which]
    results = {}
    for name in names:
        if name == "numpy":
            t0 = time.perf_counter()
            _numpy_model(0)
            print(f"numpy setup (dictionary, Jacobian; cached): {time.perf_counter() - t0:.3f} s")
        t0, c0 = time.perf_counter(), time.process_time()
        res = runs[name](a.reps, a.frames, a.snr, a.lam, a.seed, tuple(a.methods), a.progress)
        dt, cpu = time.perf_counter() - t0, time.process_time() - c0
        results[name] = res
        print(
            f"\n{name}: {a.reps} reps x {a.frames} frames x {len(a.snr)} SNRs, "
            f"lam={a.lam:g}: {dt:.3f} s wall, {cpu:.3f} s CPU (mean MAE over reps)"
        )
        print(_table(res, a.methods, a.snr))
    if len(results) == 2:
        diff = max(
            np.max(np.abs(results["pyeit"][k] - results["numpy"][k])) for k in results["numpy"]
        )
        print(f"\nmax |MAE_pyeit - MAE_numpy| over all (method, snr, rep): {diff:.3e}")


if __name__ == "__main__":
    main()
