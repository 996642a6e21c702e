"""Online tracking throughput: ``OnlineTracker.update`` frames per second, including the
Python call per frame, one core (the kernel is serial).

1. The paper's emission on the paper's inverse mesh (~153 states), fixed lag ``--lag``.
2. The likelihood emission on a state mesh of ``--state-h0`` (862 elements at 0.09), the
   Gaussian motion model of ``--step``, fixed lag ``--lag``, variances from ``calibrate``
   on the frames: real frames from the experiment's simulation (``build_setup``,
   ``simulate_paths``, ``simulate_frames`` at ``--snr``), repeated to ``--frames``.
3. The same with ``et.track``'s choices: the automatic state mesh, step and resolution
   from ``calibrate`` on the first 500 frames.

The rate is measured over the second half of the frames as well, to show that the cost of
a frame does not grow with the frames already tracked.

    python benches/bench_online.py [--frames 20000] [--lag 10]
"""

import argparse
import os
import time

import numpy as np

import eittrack_rs as et
from eittrack_rs.experiment.config import Config
from eittrack_rs.experiment.setup import build_setup
from eittrack_rs.experiment.simulation import noise_seeds, simulate_frames, simulate_paths


def rate(tracker, y):
    """(frames/s over all frames, over the second half)."""
    for yt in y[:100]:  # warm-up
        tracker.update(yt)
    tracker.reset()
    half = len(y) // 2
    t0 = time.perf_counter()
    for yt in y[:half]:
        tracker.update(yt)
    t1 = time.perf_counter()
    for yt in y[half:]:
        tracker.update(yt)
    t2 = time.perf_counter()
    return len(y) / (t2 - t0), (len(y) - half) / (t2 - t1)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=20000)
    ap.add_argument("--lag", type=int, default=10)
    ap.add_argument("--state-h0", type=float, default=0.09)
    ap.add_argument("--step", type=float, default=0.12)
    ap.add_argument("--snr", type=float, default=40.0)
    args = ap.parse_args(argv)
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    cfg = Config()
    setup = build_setup(cfg)
    paths = simulate_paths(setup, cfg, 11, 1)
    y = simulate_frames(setup, paths, args.snr, noise_seeds(11, 1, 0))[0]
    y = np.ascontiguousarray(np.resize(y, (args.frames, y.shape[1])))

    paper = et.OnlineTracker(setup.inverse_mesh, lag=args.lag)
    r, r2 = rate(paper, y)
    print(
        f"paper emission, {setup.inverse_mesh.n_elements} states, lag {args.lag}: "
        f"{r:,.0f} frames/s (second half {r2:,.0f})"
    )
    sm = et.disk_mesh(16, h0=args.state_h0, seed=cfg.mesh_seed + 1)
    lik = et.OnlineTracker(
        setup.inverse_mesh,
        lag=args.lag,
        emission="likelihood",
        estimate="posterior_mean",
        state_mesh=sm,
        step=args.step,
    ).calibrate(y[:500])
    r, r2 = rate(lik, y)
    print(
        f"likelihood emission, {sm.n_elements} states, step {args.step}, lag {args.lag}, "
        f"{args.snr:g} dB: {r:,.0f} frames/s (second half {r2:,.0f})"
    )
    auto = et.OnlineTracker(
        setup.inverse_mesh, lag=args.lag, emission="likelihood", estimate="posterior_mean"
    ).calibrate(y[:500])
    r, r2 = rate(auto, y)
    print(
        f"likelihood emission, et.track's choices ({auto.state_mesh.n_elements} states, step "
        f"{auto.step_:.3f}), lag {args.lag}, {args.snr:g} dB: {r:,.0f} frames/s "
        f"(second half {r2:,.0f})"
    )


if __name__ == "__main__":
    main()
