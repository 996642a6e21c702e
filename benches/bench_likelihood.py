"""Likelihood-HMM benchmark on real likelihood emissions, one run.

Data: the experiment's setup (``build_setup``: forward mesh, dictionary), one true path
(``simulate_paths``) and its noisy frames (``simulate_frames``) at ``--snr``; the emissions
are ``LikelihoodEmission`` on a state mesh (``disk_mesh(16, h0)``, another mesh seed), the
motion model ``Transition.gaussian(state_mesh, step, 3)``.

1. Forward-backward on the ~900-state mesh: ours (``_core.posterior_batch``, scaled linear
   space, marginals materialised for the comparison) against hmmlearn's compiled dense
   ``_hmmc.forward_log`` + ``backward_log`` (row-stochastic: it gets ``P.T``), same
   emissions, prior and transition; the largest marginal difference and the
   log-likelihood difference.
2. One 500-frame sequence end to end at ~2,000 and ~6,000 states: emissions
   (``profiled_emission``), a step search of ``--steps`` forward passes over a log-spaced
   bracket (one ``GaussianKernel`` for all of them), one forward-backward (means and
   spreads) at the best step. The dictionary of the state mesh is built beforehand (it
   depends on the mesh only).

    python benches/bench_likelihood.py [--snr 40] [--step 0.12]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

import eittrack_rs as et
from eittrack_rs import _core
from eittrack_rs.experiment.config import Config
from eittrack_rs.experiment.setup import build_setup
from eittrack_rs.experiment.simulation import noise_seeds, simulate_frames, simulate_paths
from eittrack_rs.track.likelihood import LikelihoodEmission


def timed(fn, *args, **kw):
    t0 = time.perf_counter()
    out = fn(*args, **kw)
    return time.perf_counter() - t0, out


def frames(setup, cfg, snr, seed=7):
    paths = simulate_paths(setup, cfg, seed, 1)
    return simulate_frames(setup, paths, snr, noise_seeds(seed, 1, 0))[0]


def versus_hmmlearn(setup, cfg, y, h0, step):
    from hmmlearn import _hmmc

    sm = et.disk_mesh(16, h0=h0, seed=cfg.mesh_seed + 1)
    le = LikelihoodEmission(sm).log_emission(y)
    trans = _core.Transition.gaussian(sm, step, 3.0)
    pi = trans.stationary()
    lp = np.log(pi)
    t_ours, (_, _, ll, post) = timed(
        _core.posterior_batch, le[None], trans, lp, sm.centroids, marginals=True
    )
    p_dense = et.transition_matrix(sm, step=step).toarray()
    transmat = np.ascontiguousarray(p_dense.T)
    t0 = time.perf_counter()
    ll_h, fwd = _hmmc.forward_log(pi, transmat, le)
    bwd = _hmmc.backward_log(pi, transmat, le)
    t_h = time.perf_counter() - t0
    g = fwd + bwd
    g = np.exp(g - g.max(axis=1, keepdims=True))
    g /= g.sum(axis=1, keepdims=True)
    err = float(np.abs(g - post[0]).max())
    print(
        f"forward-backward, {sm.n_elements} states, T={len(y)}, step {step}, "
        f"nnz {trans.csc()[1].size:,}: ours {t_ours * 1e3:.1f} ms, hmmlearn forward_log + "
        f"backward_log {t_h:.2f} s: {t_h / t_ours:.0f}x; max |marginal diff| {err:.1e}, "
        f"|ll diff| {abs(ll[0] - ll_h):.1e} (ll {ll[0]:.6g})"
    )


def end_to_end(setup, cfg, y, h0, n_steps, lo, hi):
    sm = et.disk_mesh(16, h0=h0, seed=cfg.mesh_seed + 1)
    t_dict, lik = timed(LikelihoodEmission, sm)
    t0 = time.perf_counter()
    le = lik.log_emission(y)[None]
    t_em = time.perf_counter() - t0
    steps = np.geomspace(lo, hi, n_steps)
    kernel = _core.GaussianKernel(sm, 3.0 * hi)
    t_kernel = time.perf_counter() - t0 - t_em
    best, best_ll, nnz = None, -np.inf, []
    for s in steps:
        tr = kernel.transition(float(s), 3.0)
        nnz.append(tr.csc()[1].size)
        ll = float(_core.log_likelihood_batch(le, tr, np.log(tr.stationary())).sum())
        if ll > best_ll:
            best, best_ll = float(s), ll
    t_search = time.perf_counter() - t0 - t_em - t_kernel
    tr = kernel.transition(best, 3.0)
    means, spread, _, _ = _core.posterior_batch(le, tr, np.log(tr.stationary()), sm.centroids)
    total = time.perf_counter() - t0
    print(
        f"{sm.n_elements} states, T={y.shape[0]}: emissions {t_em:.3f} s, kernel "
        f"{t_kernel:.3f} s, {n_steps} forward passes over steps {lo}..{hi} "
        f"(nnz {min(nnz):,}..{max(nnz):,}) {t_search:.3f} s, forward-backward at step "
        f"{best:.3f} {total - t_em - t_kernel - t_search:.3f} s; total {total:.3f} s "
        f"(dictionary, beforehand: {t_dict:.1f} s)"
    )


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--snr", type=float, default=40.0)
    ap.add_argument("--step", type=float, default=0.12)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--bracket", type=float, nargs=2, default=(0.04, 0.16))
    ap.add_argument("--sizes", type=float, nargs="*", default=(0.058, 0.034))
    args = ap.parse_args(argv)
    cfg = Config()
    setup = build_setup(cfg)
    y = frames(setup, cfg, args.snr)
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    versus_hmmlearn(setup, cfg, y, cfg.state_h0, args.step)
    for h0 in args.sizes:
        end_to_end(setup, cfg, y, h0, args.steps, *args.bracket)


if __name__ == "__main__":
    main()
