"""Multi-target benchmark (issue 12's speed targets): ``et.track_multi`` on one 500-frame
sequence of the multi scenario (rep 0 at 40 dB, up to 3 targets) against ``et.track(y, mesh)``
(the single-target tracker, on the scenario's forward mesh) on the same frames, and
``et.OnlineMultiTracker`` (lag 5) frames per second. Wall and process (CPU) time; BLAS pinned
to one thread so that the figures are one core's; three runs, each tracker warm (its model
built before). Targets: track_multi <= 2 s and <= 20x
et.track; online >= 500 frames/s. With ``--survey R``, also every sequence of reps 0..R-1 of the
scenario at each SNR (the experiment's seed): track_multi's CPU time and its ratio to et.track
on each, which vary with the sequence (how many targets, how close, how many sweeps). Also one
scan for one more target (``TargetScan``) with and without the products in the span.
``--presence path`` times ``track_multi(presence="path")`` (the default is the package's,
"marginal").

    /work/venv/bin/python benches/bench_multi.py [--survey 5] [--presence path]
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

import eittrack_rs as et  # noqa: E402
from eittrack_rs.experiment.config import Config  # noqa: E402
from eittrack_rs.experiment.multi import build_multi_setup, sequence  # noqa: E402


def timed(f):
    w, c = time.perf_counter(), time.process_time()
    out = f()
    return out, time.perf_counter() - w, time.process_time() - c


def scan_timing(s, y) -> None:
    """One 500-frame ``TargetScan.scan`` beside the greedy fit of two others (8 basis rows
    per frame), with and without the products in the directions' span, alternating."""
    from eittrack_rs import _core

    m = s.model
    signal, basis = m.fit(y, m.greedy_states(y, 2))
    rho2 = np.linspace(0.001, 0.02, 8)
    scans = {
        "plain": _core.TargetScan(m.directions, m.scales),
        "span": _core.TargetScan(m.directions, m.scales, m.emission.span_[0]),
    }
    best = dict.fromkeys(scans, np.inf)
    for _ in range(5):
        for name, sc in scans.items():
            _, _, c = timed(
                lambda sc=sc: sc.scan(y, signal, basis, 1e-6, rho2, 20.0, (0.01, 0.002))
            )
            best[name] = min(best[name], c)
    print(
        "scan, 500 frames beside two others: "
        + ", ".join(f"{k} {v * 1e3:.1f} ms" for k, v in best.items())
    )


def survey(reps: int, presence: str) -> None:
    cfg = Config(reps=reps)
    s = build_multi_setup(cfg)
    et.track(sequence(s, cfg.seed, 0, 0)[1], s.forward_mesh)  # warm, as in main()
    rows = []
    for si, snr in enumerate(cfg.snrs):
        for rep in range(reps):
            _, y = sequence(s, cfg.seed, rep, si)
            _, wm, cm = timed(lambda y=y: et.track_multi(y, None, model=s.model, presence=presence))
            _, ws, cs = timed(lambda y=y: et.track(y, s.forward_mesh))
            rows.append((cm, cm / cs, wm, wm / ws))
            print(
                f"  {snr:.0f} dB rep {rep}: track_multi {cm:.2f} s CPU, {cm / cs:.1f}x et.track; "
                f"{wm:.2f} s wall, {wm / ws:.1f}x"
            )
    a = np.array(rows)
    for name, col in (("CPU", 0), ("wall", 2)):
        x, r = a[:, col], a[:, col + 1]
        print(
            f"survey, {len(a)} sequences, {name}: track_multi {x.min():.2f}-{x.max():.2f} s "
            f"(median {np.median(x):.2f}), {r.min():.1f}-{r.max():.1f}x et.track "
            f"(median {np.median(r):.1f}x; {(r <= 20).sum()} at most 20x)"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--survey", type=int, default=0, metavar="R", help="reps per SNR to survey")
    ap.add_argument(
        "--presence",
        default="marginal",
        choices=("path", "marginal"),
        help="track_multi(presence=)",
    )
    args = ap.parse_args()
    cfg = Config(reps=1, frames=500, snrs=(40.0,))
    s = build_multi_setup(cfg)
    _, y = sequence(s, 0, 0, 0)
    # Both warm: et.track keeps the model its first call builds (state mesh, dictionary:
    # 0.04-0.06 s, which a first call against a prebuilt JointLikelihood would count).
    r = et.track_multi(y, None, model=s.model, presence=args.presence)
    et.track(y, s.forward_mesh)
    for _ in range(3):
        _, wm, cm = timed(lambda: et.track_multi(y, None, model=s.model, presence=args.presence))
        _, ws, cs = timed(lambda: et.track(y, s.forward_mesh))
        print(
            f"track_multi {wm:.2f} s wall, {cm:.2f} s CPU; et.track {ws:.3f} s wall, "
            f"{cs:.3f} s CPU; ratio (CPU) {cm / cs:.1f}x"
        )
    print(f"track_multi's counts: {sorted(set(r.counts.tolist()))}")
    scan_timing(s, y)
    ot = et.OnlineMultiTracker(None, model=s.model, lag=5)
    ot.noise_var, ot.mismatch_ratio, ot.mismatch_dof = r.noise_var, r.mismatch_ratio, r.mismatch_dof
    ot.amplitude_prior = r.amplitude_prior
    ot.set_step(r.step)
    _, wo, co = timed(lambda: [ot.update(f) for f in y])
    print(f"OnlineMultiTracker: {len(y) / wo:.0f} frames/s wall, {len(y) / co:.0f} frames/s CPU")
    if args.survey:
        survey(args.survey, args.presence)


if __name__ == "__main__":
    main()
