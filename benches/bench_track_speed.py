"""``et.track(y, mesh)`` against the paper's HMM ``track_hmm(y, mesh)`` (GMM included) on the
same 500-frame sequences of the paper's experiment, measured in one run (issue 11 asks for at
most 4x).

    python benches/bench_track_speed.py [--reps 3] [--snr 100,40,20]

Each call is timed as a user makes it (the mesh given, everything else automatic), best of
``--repeat`` after one warm-up call; prints the seconds, the ratio and each stage of et.track.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

import eittrack_rs as et
from eittrack_rs.experiment.config import Config
from eittrack_rs.experiment.setup import build_setup
from eittrack_rs.experiment.simulation import noise_seeds, simulate_frames, simulate_paths


def best_of(f, seq, mesh, repeat: int):
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = f(seq, mesh)
        times.append(time.perf_counter() - t0)
    return min(times), out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--snr", default="100,40,20")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    snrs = tuple(float(s) for s in args.snr.split(","))
    cfg = Config(reps=args.reps, snrs=snrs)
    setup = build_setup(cfg)
    mesh = setup.inverse_mesh
    paths = simulate_paths(setup, cfg, cfg.seed, cfg.reps)
    print(f"load {os.getloadavg()[0]:.1f}; {cfg.reps} sequences x {cfg.frames} frames per SNR")
    et.track_hmm(np.zeros((50, 192)) + 1e-9, mesh)  # warm-up: imports, GMM
    for k, snr in enumerate(snrs):
        y = simulate_frames(setup, paths, snr, noise_seeds(cfg.seed, cfg.reps, k))
        for r in range(cfg.reps):
            t_hmm, _ = best_of(et.track_hmm, y[r], mesh, args.repeat)
            t_trk, res = best_of(et.track, y[r], mesh, args.repeat)
            stages = ", ".join(f"{name} {s:.3f}" for name, s in res.info["seconds"].items())
            print(
                f"{snr:5.0f} dB rep {r}: track_hmm {t_hmm:.3f} s, et.track {t_trk:.3f} s "
                f"= {t_trk / t_hmm:.1f}x ({stages}; step {res.info['step']:.3f})"
            )


if __name__ == "__main__":
    main()
