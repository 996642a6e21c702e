"""What limits the best-fit circle of the IIRC rod's track (docs/real-data.md, "What limits
the circle"). On the CEM model of the tank (``disk_mesh(16, h0=0.1, electrode_width=0.1)``):

1. the tracks: circle rms, the radial residual's harmonics in the angle (k = 2: an ellipse)
   and its frame-to-frame jitter (the residual less its 5-frame moving average), for JAC at
   several lambda and for ``et.track``, and how far the two trackers' residuals agree;
2. the reference frame's shape: log(r_k / v0_k) less per-drive and per-measurement gains,
   and the electrode angles fitted to it (Gauss-Newton on an angular warp of the mesh, the
   disk's conformal automorphisms fixed), whose second harmonic an elliptical tank or
   electrode ring would show;
3. the same on simulated tanks (a 2 cm insulating rod on a circle of radius 0.45 in a finer
   CEM mesh): circular, circular with the rod moving while a frame's 16 drives are measured,
   and elliptical (axes 1.03 and 1 / 1.03);
4. per-channel weights for et.track's likelihood (``errors="relative"``: errors relative to
   the channel's v0; or the best-fit residual's per-channel rms), and the static residual
   subtracted; the same on the point-electrode model (the CLI's);
5. the electrode model fitted to the reference's shape (width and contact impedance), and
   et.track with the best fit;
6. the rod's size: the frames' relative changes against simulated disks', and et.track
   with a dictionary of insulating disks of radius rho (the amplitude fitted to the frames
   is 1 where rho is the rod's size to the model).

    cd /tmp && PYTHONPATH=/work/wt/iirc/python python /work/wt/iirc/benches/diagnose_iirc.py

The data file is read from ``$EITTRACK_SHARED/data/eidors/`` (default ``/work/shared``).
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import scipy.io

import eittrack_rs as et
import eittrack_rs.track.likelihood as likelihood
from eittrack_rs.track.auto import AutoTracker
from eittrack_rs.track.likelihood import relative_weights

L = 16
PROTOCOL = et.Protocol.adjacent(L)
NOMINAL = et.model.mesh.electrode_angles(L)
SHARED = Path(os.environ.get("EITTRACK_SHARED", "/work/shared"))


def kasa(c: np.ndarray) -> tuple[float, float, float]:
    """Centre and radius of the least-squares circle (the test's ``circle_fit_rms``)."""
    a = np.column_stack([2 * c, np.ones(len(c))])
    (cx, cy, cc), *_ = np.linalg.lstsq(a, (c**2).sum(axis=1), rcond=None)
    return cx, cy, float(np.sqrt(cc + cx**2 + cy**2))


def harmonic(values: np.ndarray, angle: np.ndarray, k: int) -> float:
    """Amplitude of the k-th harmonic of ``values`` as a function of ``angle``."""
    m = np.column_stack([np.cos(k * angle), np.sin(k * angle)])
    return float(np.hypot(*np.linalg.lstsq(m, values, rcond=None)[0]))


def radial(c: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Radial residual from the circle, the angle about its centre, and its radius."""
    cx, cy, r = kasa(c)
    return np.hypot(c[:, 0] - cx, c[:, 1] - cy) - r, np.arctan2(c[:, 1] - cy, c[:, 0] - cx), r


def jitter(res: np.ndarray) -> np.ndarray:
    return (res - np.convolve(res, np.ones(5) / 5, mode="same"))[2:-2]


def describe(name: str, c: np.ndarray) -> None:
    res, ang, r = radial(c)
    angle = np.unwrap(np.arctan2(c[:, 1], c[:, 0]))
    steps = np.sign(angle[-1] - angle[0]) * np.diff(angle)
    h = " ".join(f"h{k} {harmonic(res, ang, k):.4f}" for k in (1, 2, 3, 4))
    print(
        f"  {name:34s} rms {np.sqrt(np.mean(res**2)):.4f}  R {r:.3f}  {h}  "
        f"jitter {np.std(jitter(res)):.4f}  turns {(angle[-1] - angle[0]) / (2 * np.pi):+.2f}  "
        f"monotone {np.mean(steps >= -0.01):.2f}",
        flush=True,
    )


@contextmanager
def contact_impedance(z: float):
    """et.track's dictionary built with contact impedance ``z`` (its forward model takes the
    default otherwise)."""
    original = likelihood.ForwardModel
    likelihood.ForwardModel = lambda m, p: original(m, p, contact_impedance=z)
    try:
        yield
    finally:
        likelihood.ForwardModel = original


def insulating(y, mesh, weights=None, errors="absolute"):
    """JAC and et.track; ``weights`` (n_meas,): et.track's likelihood on W y and W d (the
    errors="relative" option with other weights than rms(v0) / |v0|)."""
    jac = et.track_jac(y, mesh, protocol=PROTOCOL, contrast="insulating").centers
    if weights is None:
        res = et.track(y, mesh, protocol=PROTOCOL, contrast="insulating", errors=errors)
        return jac, res.centers
    tr = AutoTracker.build(mesh, protocol=PROTOCOL, contrast="insulating")
    lik = tr.emission
    lik.set_dictionary(lik.directions_ * lik.norms_[:, None] * weights)
    tr.scales = lik.norms_ / tr.state_mesh.areas
    return jac, tr.track(np.ascontiguousarray(y * weights)).centers


# ------------------------------------------------------------------ the reference's shape


def channel_pairs() -> np.ndarray:
    """(drive, measurement) electrode of each of the 208 channels, in PROTOCOL's order."""
    return np.array(
        [(i, j) for i in range(L) for j in range(L) if not {j, (j + 1) % L} & {i, (i + 1) % L}]
    )


PAIRS = channel_pairs()
GAINS = np.zeros((len(PAIRS), 2 * L))
GAINS[np.arange(len(PAIRS)), PAIRS[:, 0]] = 1
GAINS[np.arange(len(PAIRS)), L + PAIRS[:, 1]] = 1
#: Projection off per-drive and per-measurement log-gains (the instrument's channels).
OFF_GAINS = np.eye(len(PAIRS)) - GAINS @ np.linalg.pinv(GAINS)


def warp(mesh, delta: np.ndarray):
    """The mesh with electrode e's angle moved by delta[e]: node (r, t) to (r, t + r s(t)),
    s the periodic linear interpolation of delta (topology and electrodes kept)."""
    x, y = mesh.nodes.T
    r, t = np.hypot(x, y), np.arctan2(y, x)
    a = NOMINAL % (2 * np.pi)
    order = np.argsort(a)
    ap = np.concatenate([a[order] - 2 * np.pi, a[order], a[order] + 2 * np.pi])
    t2 = t + r * np.interp(t % (2 * np.pi), ap, np.tile(delta[order], 3))
    return et.Mesh(
        np.column_stack([r * np.cos(t2), r * np.sin(t2)]), mesh.elements, mesh.electrodes
    )


def fit_angles(mesh, reference: np.ndarray, iterations: int = 3):
    """Electrode angle offsets fitted to log|r / v0| less gains; rotation and the disk's two
    other conformal automorphisms (first harmonic of delta) fixed, since the empty disk's
    voltages do not see them. Returns (delta, residual rms before, after)."""
    lref = np.log(np.abs(np.real(reference)))

    def residual(delta):
        v0 = et.ForwardModel(warp(mesh, delta), PROTOCOL).solve(1.0)
        return OFF_GAINS @ (lref - np.log(np.abs(v0)))

    fixed = 10 * np.vstack([np.ones(L), np.cos(NOMINAL), np.sin(NOMINAL)])
    delta = np.zeros(L)
    first = float(np.sqrt(np.mean(residual(delta) ** 2)))
    for _ in range(iterations):
        r0 = residual(delta)
        jac = np.column_stack([(residual(delta + 1e-3 * e) - r0) / 1e-3 for e in np.eye(L)])
        delta = (
            delta
            - np.linalg.lstsq(
                np.vstack([jac, fixed]), np.concatenate([r0, fixed @ delta]), rcond=None
            )[0]
        )
    return delta, first, float(np.sqrt(np.mean(residual(delta) ** 2)))


def describe_reference(name: str, mesh, reference: np.ndarray) -> None:
    delta, before, after = fit_angles(mesh, reference)
    print(
        f"  {name:34s} log-ratio less gains rms {before:.4f} -> {after:.4f} with fitted "
        f"electrode angles; their 2nd harmonic {harmonic(delta, NOMINAL, 2):.4f} rad",
        flush=True,
    )


# ------------------------------------------------------------------ simulated tanks


def simulated(axis: float, blur: bool, frames: int = 100, radius: float = 0.45, rod: float = 0.1):
    """Absolute frames and reference of an insulating rod (radius ``rod``: 0.1, 2 cm) turning
    2.8 times on a circle in a tank with axes (axis, 1 / axis), on a finer CEM mesh than the
    model's. ``blur``:
    drive i of a frame sees the rod i / 16 of a frame later (sequential drives)."""
    fine = et.disk_mesh(L, h0=0.04, electrode_width=0.1, seed=1)
    fine = et.Mesh(fine.nodes * [axis, 1 / axis], fine.elements, fine.electrodes)
    fwd = et.ForwardModel(fine, PROTOCOL)
    cent, size = fine.centroids, np.sqrt(fine.areas)
    drive = PAIRS[:, 0]
    omega = -2.8 * 2 * np.pi / frames

    def volts(t: float) -> np.ndarray:
        p = radius * np.array([np.cos(omega * t), np.sin(omega * t)])
        inside = np.clip((rod - np.hypot(*(cent - p).T)) / size + 0.5, 0, 1)
        return fwd.solve(1.0 - inside * (1 - 1e-3))

    out = np.zeros((frames, len(PAIRS)))
    for t in range(frames):
        if blur:
            for i in range(L):
                out[t, drive == i] = volts(t + i / L)[drive == i]
        else:
            out[t] = volts(t)
    return out, fwd.solve(1.0)


def reference_fit(ref: np.ndarray) -> None:
    """log(r / v0) less gains over electrode widths and contact impedances, and et.track on
    the best (the calibration and the dictionary with the same model)."""
    lref = np.log(np.abs(np.real(ref)))
    best = None
    for width in (0.02, 0.05, 0.1, 0.15, 0.2, 0.25):
        mesh = et.disk_mesh(L, h0=0.1, electrode_width=width)
        for z in (0.001, 0.01, 0.1, 1.0):
            v0 = et.ForwardModel(mesh, PROTOCOL, contact_impedance=z).solve(1.0)
            rms = float(np.std(OFF_GAINS @ (lref - np.log(np.abs(v0)))))
            print(f"  width {width:<5} z {z:<6} log-ratio less gains rms {rms:.4f}")
            best = min(best or (rms, width, z), (rms, width, z))
    rms, width, z = best
    mesh = et.disk_mesh(L, h0=0.1, electrode_width=width)
    with contact_impedance(z):
        y = et.calibrate(FRAMES[0], ref, et.ForwardModel(mesh, PROTOCOL, contact_impedance=z))
        describe(f"et.track, width {width}, z {z}", insulating(y, mesh)[1])


def disk_tracker(mesh, rho: float, errors: str, width: float | None = 0.1) -> AutoTracker:
    """et.track's model with each state an insulating disk of radius ``rho`` at its centroid
    (on a finer mesh with electrodes of ``width``, None: point electrodes; each element's
    share inside the disk linear over one element size)."""
    fine = et.disk_mesh(L, h0=0.05, electrode_width=width, seed=2)
    fwd = et.ForwardModel(fine, PROTOCOL)
    cent, size = fine.centroids, np.sqrt(fine.areas)
    tr = AutoTracker.build(mesh, protocol=PROTOCOL, contrast="insulating", errors=errors)
    sigma = [
        1.0 - np.clip((rho - np.hypot(*(cent - p).T)) / size + 0.5, 0, 1) * (1 - 1e-3)
        for p in tr.state_mesh.centroids
    ]
    w = relative_weights(et.ForwardModel(mesh, PROTOCOL).solve(1.0)) if errors == "relative" else 1
    lik = tr.emission
    lik.set_dictionary((fwd.solve_many(np.array(sigma)) - fwd.solve(1.0)) * w)
    tr.scales = lik.norms_ / tr.state_mesh.areas
    return tr


def disk_amplitude(tr: AutoTracker, y) -> float:
    """The median amplitude fitted to the frames in the units of the tracker's dictionary
    (for :func:`disk_tracker`'s, 1: the disk as it is)."""
    lik = tr.emission
    yw = lik.weigh(np.ascontiguousarray(y))
    proj = yw @ lik.directions_.T
    best = np.argmax(proj, axis=1)
    return float(np.median(proj[np.arange(len(y)), best] / lik.norms_[best]))


def disk_dictionary(y, mesh, rho: float, errors: str) -> tuple[np.ndarray, float]:
    """et.track with the disk dictionary of :func:`disk_tracker`, and :func:`disk_amplitude`."""
    tr = disk_tracker(mesh, rho, errors)
    return tr.track(np.ascontiguousarray(y)).centers, disk_amplitude(tr, y)


def rod_changes(frames: np.ndarray, ref: np.ndarray) -> str:
    rel = np.abs((np.real(frames) - np.real(ref)) / np.real(ref))
    return f"relative change median {np.median(rel):.3f}, largest {rel.max():.2f}"


FRAMES: list = []


def main() -> None:
    print(f"load average {os.getloadavg()}")
    data = scipy.io.loadmat(SHARED / "data" / "eidors" / "iirc_data_2006.mat")
    frames = et.from_eidors_layout(data["v_rotate"])
    ref = et.from_eidors_layout(data["v_reference"])[0]
    mesh = et.disk_mesh(L, h0=0.1, electrode_width=0.1)
    fwd = et.ForwardModel(mesh, PROTOCOL)
    y = et.calibrate(frames, ref, fwd)
    FRAMES.append(frames)

    print("1. the IIRC tracks")
    for lam in (0.001, 0.003, 0.01, 0.03, 0.1):
        jac = et.track_jac(y, mesh, protocol=PROTOCOL, contrast="insulating", lam=lam).centers
        describe(f"JAC lambda {lam}", jac)
    jac, auto = insulating(y, mesh)
    describe("et.track", auto)
    (rj, _, _), (ra, _, _) = radial(jac), radial(auto)
    print(
        f"  JAC vs et.track: radial residuals correlate {np.corrcoef(rj, ra)[0, 1]:.2f}, "
        f"their jitters {np.corrcoef(jitter(rj), jitter(ra))[0, 1]:.2f}"
    )
    angle = np.unwrap(np.arctan2(auto[:, 1], auto[:, 0]))
    print(
        "  et.track's mean angle step per 20 frames (rad): "
        + " ".join(f"{np.diff(angle)[i : i + 20].mean():+.3f}" for i in range(0, 99, 20))
    )

    print("2. the reference frame")
    describe_reference("IIRC v_reference", mesh, ref)

    print("3. simulated tanks (the model's own physics)")
    for axis, blur in ((1.0, False), (1.0, True), (1.03, False)):
        f, r = simulated(axis, blur)
        name = f"axes {axis}/{1 / axis:.3f}{', rod moving within a frame' if blur else ''}"
        print(f" {name}")
        sj, sa = insulating(et.calibrate(f, r, fwd), mesh)
        describe("JAC", sj)
        describe("et.track", sa)
        describe_reference("its reference", mesh, r)

    print("4. et.track with per-channel weights, and the static residual removed")
    v0 = np.abs(fwd.solve(1.0))
    lik = AutoTracker.build(mesh, protocol=PROTOCOL, contrast="insulating").emission
    proj = y @ lik.directions_.T
    best = np.argmax(proj, axis=1)
    resid = y - proj[np.arange(len(y)), best][:, None] * lik.directions_[best]
    sd = np.sqrt(np.mean(resid**2, axis=0))
    r = np.corrcoef(sd, v0)[0, 1]
    print(f"  best-fit residual's per-channel rms vs |v0|: correlation {r:.2f}")
    describe('errors="relative" (weights 1 / |v0|)', insulating(y, mesh, errors="relative")[1])
    describe("weights 1 / residual rms", insulating(y, mesh, 1 / sd)[1])
    static = insulating(y - resid.mean(axis=0), mesh)
    describe("static residual removed: JAC", static[0])
    describe("static residual removed: et.track", static[1])
    point = et.disk_mesh(L, h0=0.1)
    yp = et.calibrate(frames, ref, et.ForwardModel(point, PROTOCOL))
    for errors in ("absolute", "relative"):
        jac, auto = insulating(yp, point, errors=errors)
        describe(f"point electrodes, errors={errors}", auto)
    describe("point electrodes, JAC", jac)

    print("5. the electrode model fitted to the reference")
    reference_fit(ref)

    print("6. the rod's size")
    print(f"  IIRC frames: {rod_changes(frames, ref)}")
    for rho in (0.1, 0.2):
        f, r = simulated(1.0, False, rod=rho)
        print(f"  simulated rod of radius {rho}: {rod_changes(f, r)}")
        if rho == 0.2:
            sim = et.calibrate(f, r, fwd)
            describe("  et.track", insulating(sim, mesh)[1])
            centers, amp = disk_dictionary(sim, mesh, rho, "absolute")
            describe(f"  its disk dictionary rho {rho} (amplitude {amp:.2f})", centers)
    for errors in ("absolute", "relative"):
        for rho in (0.1, 0.15, 0.2, 0.25, 0.3):
            centers, amp = disk_dictionary(y, mesh, rho, errors)
            describe(f"{errors}, rho {rho} (amplitude {amp:.2f})", centers)
    print(f"load average {os.getloadavg()}")


if __name__ == "__main__":
    main()
