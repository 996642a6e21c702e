"""Two checks behind docs/multi-target.md, "A mismatch that depends on the position" (issue 12).

``profile``: does a per-state mismatch profile from the model alone predict a single
target's relative residual, position by position, better than one constant? Every element
of the scenario's forward mesh (h0 = 0.15, not the state mesh) is a target once, its
noise-free voltages from the forward mesh's ``JointModel``; the state model fits it (one
greedy state, its joint fit with the local correction) and the ratio |r|^2 / |s|^2 is
compared with two profiles of the fitted state i, over its four children f (unit responses
u_f of the state mesh refined once): ``own``, mean_f 1 - (d_i . u_f)^2 (what the state's
direction misses), and ``own+corr``, mean_f 1 - (d_i . u_f)^2 - |N_i u_f|^2 (what the
direction and the local correction N_i miss: what the fit misses), by the spread of
log(ratio / g), Spearman's correlation and the medians by radius (the profile scaled by
its median ratio).

``misses``: on the frames of the scenario (reps 0-2 at the SNR index given, default 3 =
40 dB) where ``track_multi`` reports fewer targets than there are, the noise-free mismatch
m of the found targets (their true forward-mesh voltages less the model's fit of the
found states) along each missed target's state direction u' (off the fitted span):
(u' . m)^2 / (|m|^2 / n), 1 on average for an isotropic mismatch, against the same at a
random state 0.25 or more from the found ones; and the missed target's own energy on u'
over the isotropic variance sigma^2 + rho_med^2 |s|^2 / n and over sigma^2 + (u' . m)^2.

    cd /tmp && PYTHONPATH=/work/wt/multicount/python python \
        /work/wt/multicount/benches/mismatch_profile.py [profile] [misses [SNR_INDEX]]
"""

from __future__ import annotations

import os
import sys

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from scipy.optimize import linear_sum_assignment  # noqa: E402
from scipy.stats import spearmanr  # noqa: E402

from eittrack_rs.experiment.config import Config  # noqa: E402
from eittrack_rs.experiment.multi import build_multi_setup, sequence  # noqa: E402
from eittrack_rs.track.multi import track_multi  # noqa: E402

RADIUS_BINS = (0.0, 0.4, 0.6, 0.75, 0.85, 1.0)
QUANTILES = (0.1, 0.25, 0.5, 0.75, 0.9)


def candidates(model) -> dict:
    d = model.children.directions  # (M, 4, n), unit
    own = np.einsum("mn,mcn->mc", model.directions, d)
    corr = np.einsum("mkn,mcn->mck", model.correction, d)
    return {
        "constant": np.ones(model.n_states),
        "own": (1 - own**2).mean(axis=1),
        "own+corr": (1 - own**2 - (corr**2).sum(axis=2)).mean(axis=1),
    }


def profile(setup) -> None:
    model, fm = setup.model, setup.forward_mesh
    elements = np.arange(fm.n_elements)[:, None]
    y = setup.joint.contributions_batch(elements, float(setup.cfg.target)).sum(axis=1)
    states = model.greedy_states(y, 1)
    signal, _ = model.fit(y, states)
    r = y - signal
    ratio = np.einsum("ij,ij->i", r, r) / np.einsum("ij,ij->i", signal, signal)
    bins = np.digitize(np.linalg.norm(fm.centroids, axis=1), RADIUS_BINS[1:-1])
    lr = np.log(ratio)
    print(
        f"{fm.n_elements} targets: ratio median {np.median(ratio):.4g}, range "
        f"{ratio.min():.3g}-{ratio.max():.3g}; radius bins {RADIUS_BINS}"
    )
    for name, g in candidates(model).items():
        lg = np.log(g[states[:, 0]])
        resid = lr - lg
        scale = np.exp(np.median(resid))
        rho = spearmanr(lr, lg).statistic if np.ptp(lg) > 0 else 0.0
        binned = " ".join(
            f"{np.median(ratio[bins == b]):.4f}/{np.median(scale * np.exp(lg[bins == b])):.4f}"
            for b in range(len(RADIUS_BINS) - 1)
        )
        print(
            f"  {name:>8}: sd of log(ratio / g) {resid.std():.3f}, Spearman {rho:.3f}; "
            f"measured/predicted by radius {binned}"
        )


def off_span(model, q, state):
    """State ``state``'s unit direction off the orthonormal rows ``q``, normalised."""
    u = model.directions[state] - q.T @ (q @ model.directions[state])
    return u / np.linalg.norm(u)


def misses(setup, snr_index: int) -> None:
    model, fc, n = setup.model, setup.forward_mesh.centroids, setup.model.n_meas
    rng = np.random.default_rng(0)
    at_miss, at_random, over_iso, over_dir = [], [], [], []
    for rep in range(3):
        sc, y = sequence(setup, setup.cfg.seed, rep, snr_index)
        r = track_multi(y, None, max_targets=3, model=model)
        v_rho = float(np.median(r.mismatch_ratio))
        for t in range(len(y)):
            el = sc.elements[t][sc.elements[t] >= 0]
            est = np.asarray(r.centers[t]).reshape(-1, 2)
            if len(est) == 0 or len(est) >= len(el):
                continue
            c = setup.joint.contributions_batch(np.ascontiguousarray(el[None]), setup.cfg.target)
            c = c[0]
            found_true, _ = linear_sum_assignment(((fc[el][:, None] - est[None]) ** 2).sum(-1))
            found = r.states[:, t][r.states[:, t] >= 0]
            clean = c[found_true].sum(axis=0)
            signal, basis = model.fit(clean[None], found[None])
            m = clean - signal[0]
            q = basis[0][np.abs(basis[0]).max(axis=1) > 0]
            far = np.flatnonzero(model.blocked(found[None])[0] == 0)
            for k in np.setdiff1d(np.arange(len(el)), found_true):
                u = off_span(model, q, int(np.argmin(((model.centroids - fc[el[k]]) ** 2).sum(1))))
                at_miss.append((u @ m) ** 2 / (m @ m / n))
                ur = off_span(model, q, int(rng.choice(far)))
                at_random.append((ur @ m) ** 2 / (m @ m / n))
                own = (u @ c[k]) ** 2
                over_iso.append(own / (r.noise_var + v_rho * (signal[0] @ signal[0]) / n))
                over_dir.append(own / (r.noise_var + (u @ m) ** 2))
    print(
        f"{setup.cfg.snrs[snr_index]:.0f} dB, reps 0-2: {len(at_miss)} missed targets; "
        f"quantiles {QUANTILES}"
    )
    for name, v in [
        ("(u'.m)^2 / (|m|^2/n), missed target's state", at_miss),
        ("(u'.m)^2 / (|m|^2/n), a random state >= 0.25 away", at_random),
        ("missed target's energy / isotropic variance", over_iso),
        ("missed target's energy / (sigma^2 + (u'.m)^2)", over_dir),
    ]:
        print(f"  {name}: {np.round(np.quantile(v, QUANTILES), 3)}, mean {np.mean(v):.3f}")


def main() -> None:
    print(f"load {os.getloadavg()}", flush=True)
    args = sys.argv[1:] or ["profile", "misses"]
    setup = build_multi_setup(Config(reps=3))
    if "profile" in args:
        profile(setup)
    if "misses" in args:
        i = args.index("misses")
        snr = int(args[i + 1]) if len(args) > i + 1 and args[i + 1].isdigit() else 3
        misses(setup, snr)
    print(f"load {os.getloadavg()}", flush=True)


if __name__ == "__main__":
    main()
