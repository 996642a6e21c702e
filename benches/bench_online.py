"""Online tracking throughput: OnlineTracker.update frames per second at the paper's
inverse mesh (~153 states), paper emission, fixed lag 5, one core (the kernel is serial).

    python benches/bench_online.py [--frames 20000] [--lag 5]
"""

import argparse
import time

import numpy as np

import eittrack_rs as et


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=20000)
    ap.add_argument("--lag", type=int, default=5)
    args = ap.parse_args(argv)
    mesh = et.disk_mesh(16, h0=0.212)
    y = np.random.default_rng(0).normal(scale=1e-3, size=(args.frames, 192))
    tracker = et.OnlineTracker(mesh, lag=args.lag)
    for yt in y[:100]:  # warm-up
        tracker.update(yt)
    tracker.reset()
    t0 = time.perf_counter()
    for yt in y:
        tracker.update(yt)
    dt = time.perf_counter() - t0
    print(
        f"{mesh.n_elements} states, lag {args.lag}: {args.frames} frames in {dt:.3f} s = "
        f"{args.frames / dt:,.0f} frames/s (including the Python call per frame)"
    )


if __name__ == "__main__":
    main()
