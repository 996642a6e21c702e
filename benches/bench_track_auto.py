"""et.track's automatic choices on the paper's experiment data: mean error and seconds per
sequence for a given state-mesh refinement of the inverse mesh (docs/likelihood.md).

    python benches/bench_track_auto.py --reps 10 --levels 2 --snr 100,20

``--levels auto`` (default) is et.track's own rule. Prints, per SNR, the mean error over the
repetitions, the chosen steps and the seconds per sequence by stage.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from eittrack_rs.experiment.config import Config
from eittrack_rs.experiment.setup import build_setup
from eittrack_rs.experiment.simulation import noise_seeds, simulate_frames, simulate_paths
from eittrack_rs.track.auto import AutoTracker


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--reps", type=int, default=4)
    ap.add_argument("--levels", default="auto")
    ap.add_argument("--snr", default="100,40,20")
    args = ap.parse_args()
    cfg = Config(reps=args.reps)
    setup = build_setup(cfg)
    paths = simulate_paths(setup, cfg, cfg.seed, cfg.reps)
    inv = setup.inverse_mesh
    sm = "auto" if args.levels == "auto" else inv.refined(int(args.levels))
    tracker = AutoTracker.build(inv, state_mesh=sm)
    print(f"load {os.getloadavg()[0]:.1f}; {tracker.state_mesh.n_elements} states")
    for s in (float(v) for v in args.snr.split(",")):
        k = list(cfg.snrs).index(s)
        y = simulate_frames(setup, paths, s, noise_seeds(cfg.seed, cfg.reps, k))
        t0 = time.perf_counter()
        res = [tracker.track(seq) for seq in y]
        dt = (time.perf_counter() - t0) / cfg.reps
        truth = setup.forward_mesh.centroids[paths]
        err = np.mean([np.linalg.norm(r.centers - t, axis=1).mean() for r, t in zip(res, truth)])
        stages = {
            key: np.mean([r.info["seconds"][key] for r in res])
            for key in ("emission", "step search", "shape search and forward-backward")
        }
        steps = np.round([r.info["step"] for r in res], 3)
        print(f"{s:g} dB: mean error {err:.4f}, steps {steps}, {dt:.2f} s/sequence {stages}")


if __name__ == "__main__":
    main()
