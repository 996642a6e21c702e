"""The resolution rule of ``et.track`` measured: the final pass on the automatic state mesh
against the pass on the search mesh (one refinement coarser) at the same step, on the
paper's setup, and the search posterior's median spread in the search mesh's element sizes.

    python benches/bench_resolution.py [--reps 6] [--snr 100,40,30,25,22,20,15] [--seed 7]

Prints per SNR the mean error of each pass, the relative loss of the coarse one, and the
spread / h that the rule (``auto.RESOLVED_SPREAD``) compares.
"""

from __future__ import annotations

import argparse

import numpy as np

import eittrack_rs as et
from eittrack_rs.experiment.config import Config
from eittrack_rs.experiment.methods import mean_errors
from eittrack_rs.experiment.setup import build_setup
from eittrack_rs.experiment.simulation import noise_seeds, simulate_frames, simulate_paths
from eittrack_rs.track.auto import RESOLVED_SPREAD, AutoTracker, element_size


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--reps", type=int, default=6)
    ap.add_argument("--snr", default="100,40,30,25,22,20,15")
    ap.add_argument("--seed", type=int, default=7)
    a = ap.parse_args()
    snrs = tuple(float(s) for s in a.snr.split(","))
    cfg = Config(reps=a.reps, snrs=snrs)
    setup = build_setup(cfg)
    mesh = setup.inverse_mesh
    paths = simulate_paths(setup, cfg, a.seed, cfg.reps)
    tracker = AutoTracker.build(mesh)
    search = tracker.search.state_mesh
    h = element_size(search)
    print(f"rule: stay coarse when spread >= {RESOLVED_SPREAD} h, h = {h:.4f}; {a.reps} reps")
    print("| SNR (dB) | fine pass | search-mesh pass | loss | spread / h |")
    print("|---:|---:|---:|---:|---:|")
    for k, snr in enumerate(snrs):
        y = simulate_frames(setup, paths, snr, noise_seeds(a.seed, cfg.reps, k))
        fine, coarse, spread = [], [], []
        for seq in y:
            fit = tracker.fit(seq, adapt=False)
            fine.append(fit.posterior[0])
            spread.append(fit.search_spread)
            # The pass the rule runs when it stays coarse (tests/test_auto.py: the same).
            coarse.append(et.track(seq, mesh, state_mesh=search, step=fit.step).centers)
        ef = mean_errors(paths, np.array(fine), setup).mean()
        ec = mean_errors(paths, np.array(coarse), setup).mean()
        print(f"| {snr:g} | {ef:.4f} | {ec:.4f} | {ec / ef - 1:+.1%} | {np.mean(spread) / h:.2f} |")


if __name__ == "__main__":
    main()
