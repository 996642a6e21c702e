"""Why ``et.track``'s posterior is over-confident on the IIRC tank, and what the emission's
weight, the walk's shape, a dictionary of disks of the size the amplitude prior implies, and
an error model chosen by the likelihood do to its best-fit circle (docs/real-data.md, "What
limits the circle", "The posterior" onwards). On both models of the tank (point electrodes,
the CLI's; CEM electrodes 0.1 rad wide) and both error models:

1. the posterior's spread against the track's own jitter: the position error per frame
   estimated from second differences, sqrt(mean |p_{t+1} - 2 p_t + p_{t-1}|^2 / 6) (white
   errors of rms e give 6 e^2; the rod's turning adds (r omega^2)^2 / 6, about 0.006^2);
2. the composite-likelihood weight w = v / (sigma^2 + tau^2 n / n_m) in the emission against
   the sandwich (Godambe) weight the best-fit residuals' covariance C gives along each frame's
   position sensitivities G (the derivative of the unit response u(p), orthogonal to u):
   w* = 2 v / tr((G^T G)^-1 G^T C G), C pooled over the frames or without the frame's +-2
   neighbours;
3. the track with the weight scaled (x1 .. x1/16), and the forward likelihood of the frames
   as a function of that scale with the Jacobian of a position observation (+ T log scale,
   the per-frame maximum of the log-emissions removed);
4. the walk's ring radius q = 0 .. 4, and the amplitude prior's spread x3 .. x30, at the
   fitted step;
5. a dictionary of insulating disks of radius sqrt(a0 / pi), a0 the amplitude prior's target
   area, with the weight as fitted and x1/4;
6. absolute against relative errors by the Gaussian likelihood of each model's best-fit
   residuals, the weighting's Jacobian T sum_k log W_k included, on IIRC and on the simulated
   experiment (4 repetitions per SNR), where also the weight's scan of 3. runs on 2
   sequences at 100, 40 and 20 dB, against the true positions;
7. other models: the emission whitened by the best-fit residuals' covariance (Ledoit-Wolf
   shrinkage), a state mesh refined twice (one level), and a constant-velocity
   Rauch-Tung-Striebel smoother after JAC and after et.track (white-acceleration variance
   and the measurement variance's scale, the spread's for et.track, by the Kalman
   likelihood);
8. a0 on simulated rods of radius 0.1 and 0.2 (a finer CEM mesh, as in diagnose_iirc.py);
9. the frames calibrated by the reference's per-drive and per-measurement gains only
   (fitted to log(r / v0), diagnose_iirc.GAINS), or by one gain, instead of channel by
   channel: the model's empty-tank voltages taken as wrong rather than its sensitivities.

    cd /tmp && PYTHONPATH=/path/to/eittrack-rs/python python \\
        /path/to/eittrack-rs/benches/diagnose_iirc_posterior.py
"""

from __future__ import annotations

import os
from contextlib import contextmanager

import numpy as np
import scipy.io
from diagnose_iirc import (
    GAINS,
    PROTOCOL,
    SHARED,
    describe,
    disk_amplitude,
    disk_tracker,
    kasa,
    simulated,
)
from scipy.spatial import cKDTree
from sklearn.covariance import ledoit_wolf

import eittrack_rs as et
from eittrack_rs.experiment.config import Config
from eittrack_rs.experiment.setup import build_setup
from eittrack_rs.experiment.simulation import noise_seeds, simulate_frames, simulate_paths
from eittrack_rs.track.auto import AutoTracker, CellEmission, Fit

SCALES = (1.0, 0.5, 0.25, 0.12, 0.06)
WIDTHS = {"point electrodes": None, "CEM 0.1 rad": 0.1}


def position_jitter(c: np.ndarray) -> float:
    d2 = c[2:] - 2 * c[1:-1] + c[:-2]
    return float(np.sqrt(np.mean(np.sum(d2**2, axis=1)) / 6))


def circle_rms(c: np.ndarray) -> float:
    cx, cy, r = kasa(c)
    return float(np.sqrt(np.mean((np.hypot(c[:, 0] - cx, c[:, 1] - cy) - r) ** 2)))


@contextmanager
def weight_scaled(tracker: AutoTracker, scale: float):
    """The tracker's emission weight times ``scale`` (at most 1) while inside."""
    original = tracker.cell_emission

    def scaled(y, amplitude=None, weight=None):
        return original(y, weight=min(1.0, original(y).weight * scale))

    tracker.cell_emission = scaled
    try:
        yield tracker
    finally:
        del tracker.cell_emission


def best_fit(tracker: AutoTracker, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each frame's best state and its residual, in the weighted channels."""
    lik = tracker.emission
    yw = lik.weigh(np.ascontiguousarray(y))
    x = yw @ lik.directions_.T
    k = np.argmax(x, axis=1)
    xb = np.maximum(x[np.arange(len(y)), k], 0.0)
    return k, yw - xb[:, None] * lik.directions_[k]


def sensitivities(tracker: AutoTracker) -> np.ndarray:
    """(M, n, 2): du/dp at each state by least squares over the states within 2.5 element
    sizes, the component along u removed."""
    u = tracker.emission.directions_
    c = tracker.state_mesh.centroids
    h = np.sqrt(np.mean(tracker.state_mesh.areas))
    tree = cKDTree(c)
    g = np.empty((len(c), u.shape[1], 2))
    for k in range(len(c)):
        nb = tree.query_ball_point(c[k], 2.5 * h)
        gk = np.linalg.lstsq(c[nb] - c[k], u[nb] - u[k], rcond=None)[0].T
        g[k] = gk - np.outer(u[k], u[k] @ gk)
    return g


def sandwich_variance(tracker: AutoTracker, y: np.ndarray, exclude: int | None) -> float:
    """Mean over frames of tr((G^T G)^-1 G^T C G) / 2: the residual variance along the
    frame's position sensitivities (C without the frames within ``exclude`` of it)."""
    g = sensitivities(tracker)
    k, r = best_fit(tracker, y)
    t = len(y)
    out = []
    for i in range(t):
        z = r @ g[k[i]]
        keep = np.ones(t, bool) if exclude is None else np.abs(np.arange(t) - i) > exclude
        cz = z[keep].T @ z[keep] / keep.sum()
        out.append(np.trace(np.linalg.solve(g[k[i]].T @ g[k[i]], cz)) / 2)
    return float(np.mean(out))


def scaled_likelihood(tracker: AutoTracker, y: np.ndarray, base, scale: float) -> float:
    """The forward likelihood at the fitted step and shape with the weight times ``scale``,
    the per-frame maximum removed, plus T log(scale) (a position observation's Jacobian)."""
    em = tracker.cell_emission(y, weight=min(1.0, base.info["emission_weight"] * scale))
    lc = np.ascontiguousarray(em.lc - em.lc.max(axis=1, keepdims=True))
    em = CellEmission(lc, em.within, em.noise, em.mismatch, em.amplitude, em.mismatch_dof, 1.0)
    fit = Fit(tracker, base.info["step"], base.info["motion_shape"], 0, None, em, {})
    return fit.smooth(False)[2] + len(y) * np.log(scale)


def honesty(name: str, tracker: AutoTracker, y: np.ndarray) -> None:
    base = tracker.track(y)
    i = base.info
    v = i["noise_var"] + i["mismatch_var"]
    pooled, local = (v / sandwich_variance(tracker, y, e) for e in (None, 2))
    r = best_fit(tracker, y)[1]
    ev = np.linalg.eigvalsh(r.T @ r / len(y))[::-1]
    print(
        f"  {name}: n_m {i['mismatch_dof']:.1f} of {y.shape[1]} (residual covariance: top 5 "
        f"eigenvalues {ev[:5].sum() / ev.sum():.0%} of the trace), w "
        f"{i['emission_weight']:.4f}; sandwich w* {pooled:.4f} pooled, {local:.4f} without "
        "+-2 frames",
        flush=True,
    )
    for scale in SCALES:
        with weight_scaled(tracker, scale):
            res = tracker.track(y)
        ll = scaled_likelihood(tracker, y, base, scale)
        print(
            f"    weight x{scale:<5} circle {circle_rms(res.centers):.4f}  spread rms "
            f"{np.sqrt(np.mean(res.spread**2)):.4f}  position jitter "
            f"{position_jitter(res.centers):.4f}  step {res.info['step']:.4f}  "
            f"log-likelihood + T log(scale) {ll:.1f}",
            flush=True,
        )
    rings = []
    for q in (0.0, 1.5, 2.5, 3.2, 4.0):
        fit = Fit(tracker, i["step"], q, 0, None, tracker.cell_emission(y), {})
        mean, _, ll, _ = fit.smooth(False)
        rings.append(f"q {q}: {circle_rms(mean):.4f} (ll {ll:.1f})")
    print("    ring radius at the fitted step: " + ", ".join(rings), flush=True)
    amps = []
    for scale in (3.0, 10.0, 30.0):
        em = tracker.cell_emission(y, amplitude=(i["amplitude"], i["amplitude_spread"] * scale))
        mean = Fit(tracker, i["step"], i["motion_shape"], 0, None, em, {}).smooth(False)[0]
        amps.append(f"x{scale:g}: {circle_rms(mean):.4f}")
    print("    the amplitude prior's spread " + ", ".join(amps), flush=True)


def simulated_honesty(tracker: AutoTracker, y: np.ndarray, truth: np.ndarray) -> str:
    """The weight's scan (:func:`honesty`) on a simulated sequence: the rms error against
    the spread, and the likelihood of the scale."""
    base = tracker.track(y)
    out = []
    for scale in SCALES:
        with weight_scaled(tracker, scale):
            res = tracker.track(y)
        err = np.sqrt(np.mean(np.sum((res.centers - truth) ** 2, axis=1)))
        ll = scaled_likelihood(tracker, y, base, scale)
        out.append(
            f"x{scale}: error {err:.4f} spread {np.sqrt(np.mean(res.spread**2)):.4f} ll {ll:.0f}"
        )
    return " | ".join(out)


def residual_loglik(tracker: AutoTracker, y: np.ndarray) -> float:
    """The Gaussian log-likelihood of the raw frames' best-fit residuals, variance profiled,
    per value: the weighted residuals' plus the weighting's Jacobian."""
    _, r = best_fit(tracker, y)
    w = tracker.emission.weights_
    jac = 0.0 if w is None else np.log(w).sum() / y.shape[1]
    return float(-0.5 * np.log(np.mean(r**2)) + jac)


def error_models(name: str, trackers: dict, seqs) -> str:
    """(relative - absolute) residual log-likelihood per value for each sequence."""
    out = []
    for y in seqs:
        a, r = (residual_loglik(trackers[e], y) for e in ("absolute", "relative"))
        out.append(f"{r - a:+.4f}")
    return f"  {name}: relative - absolute per value " + " ".join(out)


def whitened(tracker: AutoTracker, y: np.ndarray) -> tuple[AutoTracker, np.ndarray]:
    """A copy of the tracker whose dictionary, like the frames it returns, is multiplied by
    C^-1/2 (C the best-fit residuals' covariance, Ledoit-Wolf shrunk, scaled to keep the
    frames' size): the generalised-least-squares emission. The frames are returned in the
    tracker's raw channels (its ``weigh`` is applied again inside)."""
    _, r = best_fit(tracker, y)
    ev, vec = np.linalg.eigh(ledoit_wolf(r, assume_centered=True)[0])
    w = (vec / np.sqrt(ev)) @ vec.T * np.sqrt(np.mean(ev))
    lik = tracker.emission
    out = AutoTracker.build(
        tracker.mesh, protocol=lik.protocol, contrast=lik.contrast, errors=lik.errors
    )
    out.emission.set_dictionary((lik.directions_ * lik.norms_[:, None]) @ w.T)
    out.scales = out.emission.norms_ / out.state_mesh.areas
    raw = lik.weigh(y) @ w.T
    return out, np.ascontiguousarray(raw if lik.weights_ is None else raw / lik.weights_)


def cv_smooth(z: np.ndarray, r: np.ndarray, q: float) -> tuple[np.ndarray, float]:
    """Constant-velocity Kalman filter and RTS smoother per axis of the track ``z`` (T, 2),
    per-frame measurement variance ``r`` (T,), white-acceleration variance ``q``; returns the
    smoothed positions and the innovations' log-likelihood (from the third frame)."""
    f = np.array([[1.0, 1.0], [0.0, 1.0]])
    qm = q * np.array([[1 / 3, 1 / 2], [1 / 2, 1.0]])
    out, ll = np.empty_like(z), 0.0
    for ax in range(2):
        m, p = np.array([z[0, ax], z[1, ax] - z[0, ax]]), np.diag([r[0], 1.0])
        filt, pred = [], []
        for t in range(len(z)):
            if t:
                m, p = f @ m, f @ p @ f.T + qm
            pred.append((m, p))
            s, v = p[0, 0] + r[t], z[t, ax] - m[0]
            if t > 1:
                ll -= 0.5 * (np.log(2 * np.pi * s) + v * v / s)
            k = p[:, 0] / s
            m, p = m + k * v, p - np.outer(k, p[0])
            filt.append((m, p))
        xs = filt[-1][0]
        out[-1, ax] = xs[0]
        for t in range(len(z) - 2, -1, -1):
            (mf, pf), (mp, pp) = filt[t], pred[t + 1]
            xs = mf + pf @ f.T @ np.linalg.solve(pp, xs - mp)
            out[t, ax] = xs[0]
    return out, ll


def cv_best(z: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, float, float]:
    """:func:`cv_smooth` at the (q, scale of r) of largest likelihood on a log grid."""
    grid = [
        (q, s) for q in 10.0 ** np.arange(-6, -1.9, 0.25) for s in 10.0 ** np.arange(-2, 2.01, 0.25)
    ]
    _, q, s = max((cv_smooth(z, r * s, q)[1], q, s) for q, s in grid)
    return cv_smooth(z, r * s, q)[0], q, s


def other_models(tracker: AutoTracker, y: np.ndarray, jac: np.ndarray) -> None:
    gls, yg = whitened(tracker, y)
    res = gls.track(yg)
    describe(f"whitened, spread rms {np.sqrt(np.mean(res.spread**2)):.4f}", res.centers)
    lik = tracker.emission
    finer = et.track(
        y,
        tracker.mesh,
        protocol=lik.protocol,
        contrast=lik.contrast,
        errors=lik.errors,
        state_mesh=tracker.mesh.refined(2),
    )
    describe(f"state mesh refined(2), {finer.state_mesh.n_elements} states", finer.centers)
    base = tracker.track(y)
    smooth, q, s = cv_best(base.centers, base.spread**2 / 2)
    describe(f"et.track + CV smoother (q {q:.1e}, spread x{np.sqrt(s):.2f})", smooth)
    smooth, q, s = cv_best(jac, np.full(len(jac), 1e-3))
    describe(f"JAC + CV smoother (q {q:.1e}, sd {np.sqrt(1e-3 * s):.3f})", smooth)


def calibrations(mesh, frames: np.ndarray, ref: np.ndarray) -> None:
    f, r = np.real(frames), np.real(ref)
    ratio = r / et.ForwardModel(mesh, PROTOCOL).solve(1.0)
    log_gain = np.log(np.abs(ratio))
    separable = GAINS @ np.linalg.lstsq(GAINS, log_gain, rcond=None)[0]
    for name, g in (("separable gains", separable), ("one gain", np.median(log_gain))):
        y = np.ascontiguousarray((f - r) / (np.sign(ratio) * np.exp(g)))
        describe(
            f"{name}: JAC", et.track_jac(y, mesh, protocol=PROTOCOL, contrast="insulating").centers
        )
        for errors in ("absolute", "relative"):
            res = et.track(y, mesh, protocol=PROTOCOL, contrast="insulating", errors=errors)
            describe(f"{name}: et.track, {errors}", res.centers)


def main() -> None:
    print(f"load average {os.getloadavg()}")
    data = scipy.io.loadmat(SHARED / "data" / "eidors" / "iirc_data_2006.mat")
    frames = et.from_eidors_layout(data["v_rotate"])
    ref = et.from_eidors_layout(data["v_reference"])[0]
    for model, width in WIDTHS.items():
        mesh = et.disk_mesh(16, h0=0.1, electrode_width=width)
        y = np.ascontiguousarray(et.calibrate(frames, ref, et.ForwardModel(mesh, PROTOCOL)))
        print(model)
        jac = et.track_jac(y, mesh, protocol=PROTOCOL, contrast="insulating").centers
        describe("JAC", jac)
        print(f"  JAC position jitter {position_jitter(jac):.4f}")
        trackers = {}
        for errors in ("absolute", "relative"):
            tr = AutoTracker.build(mesh, protocol=PROTOCOL, contrast="insulating", errors=errors)
            trackers[errors] = tr
            print(" 1-4. the posterior")
            honesty(f"errors={errors}", tr, y)
            a0 = tr.track(y).info["amplitude"]
            rho = float(np.sqrt(a0 / np.pi))
            print(f" 5. disks of the amplitude prior's area: a0 {a0:.4f}, rho {rho:.3f}")
            disks = disk_tracker(mesh, rho, errors, width)
            print(f"  the frames' amplitude in the disks' units {disk_amplitude(disks, y):.2f}")
            for scale in (1.0, 0.25):
                with weight_scaled(disks, scale):
                    res = disks.track(y)
                describe(
                    f"disks, weight x{scale}, spread rms {np.sqrt(np.mean(res.spread**2)):.3f}",
                    res.centers,
                )
            print(" 7. other models")
            other_models(tr, y, jac)
        print(" 9. calibrations")
        calibrations(mesh, frames, ref)
        print(" 6. the error model by the likelihood")
        print(error_models("IIRC", trackers, [y]))
    print(" 8. a0 on simulated rods (CEM model)")
    mesh = et.disk_mesh(16, h0=0.1, electrode_width=0.1)
    for rod in (0.1, 0.2):
        f, r = simulated(1.0, False, rod=rod)
        y = np.ascontiguousarray(et.calibrate(f, r, et.ForwardModel(mesh, PROTOCOL)))
        a0 = et.track(y, mesh, protocol=PROTOCOL, contrast="insulating").info["amplitude"]
        area = np.pi * rod**2
        print(f"  rod radius {rod}: area {area:.4f}, a0 {a0:.4f} (x{a0 / area:.2f})")
    cfg = Config()
    setup = build_setup(cfg)
    trackers = {e: AutoTracker.build(setup.inverse_mesh, errors=e) for e in trackers}
    paths = simulate_paths(setup, cfg, cfg.seed, 4)
    for k, snr in enumerate(cfg.snrs):
        seqs = simulate_frames(setup, paths, snr, noise_seeds(cfg.seed, 4, k))
        print(error_models(f"simulated, {snr:g} dB", trackers, seqs))
        if snr in (100.0, 40.0, 20.0):
            for r in range(2):
                truth = setup.forward_mesh.centroids[paths[r]]
                print(
                    f"    weight scan, {r}: "
                    + simulated_honesty(trackers["absolute"], seqs[r], truth)
                )
    print(f"load average {os.getloadavg()}")


if __name__ == "__main__":
    main()
