"""``et.track_multi``'s positions and counts on a fixed evaluation set (docs/multi-target.md,
"Positions"): reps 0-2 of the multi scenario at 100, 40 and 20 dB (GOSPA and its parts,
count right, frames over / under), two single-target sequences of the single-target
experiment (seed 9, reps 0-1) at 40 and 20 dB (the error where one target is reported alone,
the share of frames said 1, and ``et.track``'s error on the same frames) and 500 frames of
pure noise at 40 dB (the share said 0). Prints the load average before and after. Parts
on the command line (scenario, single, noise; all by default), and "bic" for
``target_cost="bic"``.

    cd /tmp && PYTHONPATH=/work/wt/multiloc/python python \
        /work/wt/multiloc/benches/eval_multi_loc.py
"""

from __future__ import annotations

import os
import sys

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

import eittrack_rs as et  # noqa: E402
from eittrack_rs.experiment.config import Config  # noqa: E402
from eittrack_rs.experiment.metrics import sequence_metrics  # noqa: E402
from eittrack_rs.experiment.multi import build_multi_setup, sequence  # noqa: E402
from eittrack_rs.experiment.multi_scenario import noisy_frames  # noqa: E402
from eittrack_rs.experiment.setup import build_setup  # noqa: E402
from eittrack_rs.experiment.simulation import noise_seeds, simulate_frames, simulate_paths  # noqa: E402
from eittrack_rs.track.multi import track_multi  # noqa: E402

SINGLE_SEED = 9
#: ``track_multi(target_cost=)``: the default, "marginal", or "bic" when given on the command
#: line.
COST = ["marginal"]


def scenario(setup, snr_indices) -> None:
    cfg = setup.cfg
    for si in snr_indices:
        rows = []
        for rep in range(3):
            sc, y = sequence(setup, cfg.seed, rep, si)
            pos, ids = sc.truth(setup.forward_mesh.centroids)
            r = track_multi(y, None, max_targets=3, model=setup.model, target_cost=COST[0])
            m = sequence_metrics(pos, ids, r.centers, r.labels)
            over = sum(len(c) > len(p) for c, p in zip(r.centers, pos))
            under = sum(len(c) < len(p) for c, p in zip(r.centers, pos))
            rows.append((m.gospa, m.localisation, m.missed, m.false, m.count_right, over, under))
        a = np.array(rows)
        print(
            f"scenario {cfg.snrs[si]:.0f} dB: GOSPA {a[:, 0].mean():.4f} "
            f"({' '.join(f'{g:.4f}' for g in a[:, 0])}), parts loc/missed/false "
            f"{a[:, 1].mean():.4f}/{a[:, 2].mean():.4f}/{a[:, 3].mean():.4f}, count right "
            f"{a[:, 4].mean():.3f} ({' '.join(f'{c:.3f}' for c in a[:, 4])}), "
            f"over {a[:, 5].sum():.0f}, under {a[:, 6].sum():.0f}",
            flush=True,
        )


def single(msetup) -> None:
    cfg = Config(reps=2, seed=SINGLE_SEED)
    s = build_setup(cfg)
    paths = simulate_paths(s, cfg, cfg.seed, cfg.reps)
    for si in (3, 4):
        ys = simulate_frames(s, paths, cfg.snrs[si], noise_seeds(cfg.seed, cfg.reps, si))
        for rep in range(cfg.reps):
            truth = s.forward_mesh.centroids[paths[rep]]
            r = track_multi(ys[rep], None, max_targets=3, model=msetup.model, target_cost=COST[0])
            one = r.counts == 1
            est = np.array([c[0] for c, k in zip(r.centers, r.counts) if k == 1])
            err = np.linalg.norm(est - truth[one], axis=1).mean()
            ref = et.track(ys[rep], s.inverse_mesh)
            ref_err = np.linalg.norm(ref.centers - truth, axis=1)
            print(
                f"single {cfg.snrs[si]:.0f} dB rep {rep}: says 1 in {one.mean():.3f}, error "
                f"where alone {err:.4f}; et.track {ref_err.mean():.4f} (same frames "
                f"{ref_err[one].mean():.4f})",
                flush=True,
            )


def noise(msetup) -> None:
    cfg = msetup.cfg
    empty = np.full((500, 1), -1, dtype=np.int64)
    rng = np.random.default_rng([SINGLE_SEED, 0, 99])
    y = noisy_frames(msetup.joint, msetup.v0, cfg.target, empty, 40.0, rng)
    r = track_multi(y, None, max_targets=3, model=msetup.model, target_cost=COST[0])
    print(f"pure noise 40 dB: says 0 in {(r.counts == 0).mean():.3f}", flush=True)


def main() -> None:
    print(f"load {os.getloadavg()}", flush=True)
    args = sys.argv[1:]
    if "bic" in args:
        COST[0] = "bic"
        args.remove("bic")
    parts = args or ["scenario", "single", "noise"]
    print(f"target_cost {COST[0]}", flush=True)
    msetup = build_multi_setup(Config(reps=3))
    if "scenario" in parts:
        scenario(msetup, (0, 3, 4))
    if "single" in parts:
        single(msetup)
    if "noise" in parts:
        noise(msetup)
    print(f"load {os.getloadavg()}", flush=True)


if __name__ == "__main__":
    main()
