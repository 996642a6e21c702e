"""The step search's first three probes (the guessed step and its neighbours at
``exp(+-STEP_LOG_TOL)``) as one fused pass, ``GaussianKernel.log_likelihoods``, against three
separate ``log_likelihood_batch`` passes (each with its own transition built, as the search
did), on et.track's own cell emissions of the paper's 500-frame sequences.

    python benches/bench_fused_probes.py [--reps 3] [--snr 20,40,100] [--repeat 7]

Prints per sequence the min/median milliseconds of each, their ratio (min) and the largest
relative difference of the log-likelihoods.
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
from eittrack_rs.track import auto, motion


def timed(repeat: int, f, *args):
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = f(*args)
        times.append(time.perf_counter() - t0)
    return out, 1e3 * min(times), 1e3 * float(np.median(times))


def separate(lc, steps, tracker, kernel) -> np.ndarray:
    """The three probes as the search ran them before: a transition and a pass each."""
    out = []
    for s in steps:
        trans, lp = motion.gaussian_model(tracker.chain_mesh, s, kernel)
        out.append(motion.sequence_log_likelihood(lc, trans, lp))
    return np.array(out)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--snr", default="20,40,100")
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args()
    for snr in (float(s) for s in args.snr.split(",")):
        cfg = Config(reps=args.reps, snrs=(snr,))
        setup = build_setup(cfg)
        mesh = setup.inverse_mesh
        paths = simulate_paths(setup, cfg, cfg.seed, cfg.reps)
        y = simulate_frames(setup, paths, snr, noise_seeds(cfg.seed, cfg.reps, 0))
        et.track(y[0], mesh)  # builds and caches the tracker
        tracker, _ = auto.cached_tracker(mesh, None, "conductive", "auto")
        kernel = tracker.kernel()
        for r in range(args.reps):
            lc = np.ascontiguousarray(tracker.cell_emission(np.ascontiguousarray(y[r])).lc)
            g = motion.moment_step(lc, tracker.chain_mesh)
            steps = [g * np.exp(k * motion.STEP_LOG_TOL) for k in (1, 0, -1)]

            a, s_min, s_med = timed(args.repeat, separate, lc, steps, tracker, kernel)
            b, f_min, f_med = timed(
                args.repeat, kernel.log_likelihoods, lc, steps, 0.0, motion.CUTOFF
            )
            print(
                f"{snr:5.0f} dB rep {r}: separate {s_min:.1f}/{s_med:.1f} ms, fused "
                f"{f_min:.1f}/{f_med:.1f} ms, ratio {f_min / s_min:.2f}, "
                f"largest relative difference {np.max(np.abs(a - b) / np.abs(a)):.1e}"
            )
    print(f"load {os.getloadavg()}")


if __name__ == "__main__":
    main()
