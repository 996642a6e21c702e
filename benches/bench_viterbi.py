"""Viterbi benchmark: hmmlearn's dense Viterbi vs ``et.viterbi`` (sparse, O(T nnz)), one run.

Both decode the same random log-emissions under the paper's neighbour transition
(``et.transition_matrix``: self plus every element sharing an edge or a node) from its
stationary distribution. hmmlearn is row-stochastic: it gets ``transmat_ = P.T`` (dense)
and ``startprob_ = pi`` through ``hmmlearn._hmmc.viterbi``, the kernel behind
``BaseHMM.decode(algorithm="viterbi")`` (as in reference_experiment.py). Meshes: the paper's
153-element inverse mesh (``et.disk_mesh(16, h0=0.212)``), then ``et.ring_disk_mesh`` with
13 and 41 rings (1,014 and 10,086 states).

hmmlearn costs O(T M^2): where M >= ``--extrapolate-from`` it is timed at two short
lengths T1 < T2 and extrapolated linearly, t(T) = t(T1) + (T - T1) (t(T2) - t(T1)) / (T2 - T1),
which keeps its fixed costs (log of the dense M x M matrix) out of the per-frame slope.
The paths are compared on the frames both decoded.

Kalman filter (``--kalman``, on by default): 500 sequences x 500 frames of random difference
frames on the 153-element mesh (J from ``ForwardModel.jacobian``, A = (D+I)^-1 (S+I)), the
per-frame argmax of x(t|t): ``_core.KalmanFilter`` (gains until steady state, then batched
products) vs a numpy full recursion (covariance updated every frame, shared by the batch of
sequences, since it does not depend on the data). BLAS is pinned to 1 thread unless
``--blas-threads`` says otherwise (2 OpenBLAS threads make its small products crawl here).

    /tmp/venv/bin/python benches/bench_viterbi.py
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

import eittrack_rs as et
from eittrack_rs.track.hmm import core_transition


def median_time(repeat, fn, *args):
    """(median seconds, last result) of ``fn(*args)`` over ``repeat`` calls."""
    out, times = None, []
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn(*args)
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), out


def problem(name, rng, n_frames):
    if name == "pyeit153":
        mesh = et.disk_mesh(16, h0=0.212)
    else:
        mesh = et.ring_disk_mesh(int(name), 16)
    p = et.transition_matrix(mesh)
    trans = core_transition(p)
    pi = trans.stationary()
    le = np.log(rng.random((n_frames, mesh.n_elements)))
    return mesh.n_elements, p, trans, pi, le


def hmmlearn_viterbi(p_dense_t, pi, le):
    from hmmlearn import _hmmc

    log_prob, path = _hmmc.viterbi(pi, p_dense_t, le)
    return path, log_prob


def fmt_t(s):
    if s < 1e-3:
        return f"{s * 1e6:.0f} us"
    if s < 1.0:
        return f"{s * 1e3:.1f} ms"
    return f"{s:.2f} s"


def bench_one(name, rng, a):
    """One table row: hmmlearn vs ours on one mesh."""
    m, p, trans, pi, le = problem(name, rng, a.frames)
    lp = np.log(pi)
    t_ours, (path_o, logp_o) = median_time(a.repeat, et.viterbi, le, trans, lp)
    pt = np.ascontiguousarray(p.toarray().T)  # hmmlearn: transmat_[j, i] = P(i | j)
    if m < a.extrapolate_from:
        t_h, (path_h, logp_h) = median_time(min(a.repeat, 3), hmmlearn_viterbi, pt, pi, le)
        agree = bool(np.array_equal(path_o, path_h))
        dlogp = abs(logp_o - logp_h) / abs(logp_o)
        note = "measured"
    else:
        t1, t2 = a.short
        times = {}
        for tt in (t1, t2):
            times[tt], (path_h, logp_h) = median_time(2, hmmlearn_viterbi, pt, pi, le[:tt])
        slope = (times[t2] - times[t1]) / (t2 - t1)
        t_h = times[t1] + (a.frames - t1) * slope
        path_s, logp_s = et.viterbi(le[:t2], trans, lp)
        agree = bool(np.array_equal(path_s, path_h))
        dlogp = abs(logp_s - logp_h) / abs(logp_s)
        note = (
            f"hmmlearn extrapolated from T={t1} ({fmt_t(times[t1])}), "
            f"T={t2} ({fmt_t(times[t2])}); paths compared at T={t2}"
        )
    ns = t_ours / (p.nnz * a.frames) * 1e9
    return (
        f"{m:6d} {p.nnz:7d} {fmt_t(t_h):>10} {fmt_t(t_ours):>9} {t_h / t_ours:7.0f}x "
        f"{ns:10.2f} {agree!s:>12} {dlogp:14.1e}  {note}"
    )


def numpy_kalman_argmax(a, j, y, q=1.0, r=1.0):
    """Full recursion: P and K every frame (shared by the batch); (B, T) argmax of x(t|t)."""
    n_b, n_t, _ = y.shape
    m = a.shape[0]
    x = np.zeros((m, n_b))
    cov = q * np.eye(m)
    out = np.empty((n_b, n_t), dtype=np.int64)
    for t in range(n_t):
        if t > 0:
            x = a @ x
            cov = a @ cov @ a.T + q * np.eye(m)
        gain = np.linalg.solve(j @ cov @ j.T + r * np.eye(j.shape[0]), j @ cov).T
        x = x + gain @ (y[:, t].T - j @ x)
        cov = (np.eye(m) - gain @ j) @ cov
        out[:, t] = np.argmax(x, axis=0)
    return out


def bench_kalman(rng, n_seq, n_frames):
    from eittrack_rs import _core

    mesh = et.disk_mesh(16, h0=0.212)
    j = et.ForwardModel(mesh).jacobian(1.0)
    a_mat = _core.neighbour_state_matrix(_core.Transition.neighbour(mesh))
    y = 1e-2 * rng.standard_normal((n_seq, n_frames, j.shape[0]))
    t0 = time.perf_counter()
    kf = _core.KalmanFilter(a_mat, j, 1.0, 1.0, max_steps=n_frames)
    t_new = time.perf_counter() - t0
    t_filt, ours = median_time(3, kf.filter_argmax, y, 1.0)
    t_np, ref = median_time(1, numpy_kalman_argmax, a_mat, j, y)
    agree = float(np.mean(ours == ref))
    return (
        f"Kalman, {mesh.n_elements} states x {j.shape[0]} measurements, {n_seq} sequences x "
        f"{n_frames} frames: numpy full recursion {fmt_t(t_np)}, ours {fmt_t(t_new + t_filt)} "
        f"(gains {fmt_t(t_new)}, {kf.n_gains} until steady state; filter + argmax "
        f"{fmt_t(t_filt)}); ratio {t_np / (t_new + t_filt):.1f}x; argmax agrees on "
        f"{100 * agree:.4f}% of frames"
    )


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--meshes",
        nargs="+",
        default=["pyeit153", "13", "41"],
        help="'pyeit153' or a ring_disk n_rings",
    )
    ap.add_argument("--frames", type=int, default=500)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument(
        "--extrapolate-from", type=int, default=5000, help="M from which hmmlearn is extrapolated"
    )
    ap.add_argument("--short", type=int, nargs=2, default=[4, 12], help="T1 T2 for extrapolation")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-kalman", action="store_true")
    ap.add_argument("--kalman-size", type=int, nargs=2, default=[500, 500], help="B T")
    ap.add_argument("--blas-threads", type=int, default=1, help="0: BLAS default")
    a = ap.parse_args(argv)
    if a.blas_threads > 0:
        from threadpoolctl import threadpool_limits

        threadpool_limits(a.blas_threads)
    rng = np.random.default_rng(a.seed)
    load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"eittrack_rs {et.__version__}; T = {a.frames}; load average {load}")
    print(
        f"{'M':>6} {'nnz':>7} {'hmmlearn':>10} {'ours':>9} {'ratio':>8} "
        f"{'ns/(nnz*T)':>10} {'paths agree':>12} {'|dlogp|/|logp|':>14}  note"
    )
    for name in a.meshes:
        print(bench_one(name, rng, a), flush=True)
    if not a.no_kalman:
        print("\n" + bench_kalman(rng, *a.kalman_size), flush=True)
    load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"load average after: {load}")


if __name__ == "__main__":
    main()
