"""How many identity switches a tracker with perfect identities and counts is charged, on the
multi scenario's frames (reps 0-4, the experiment's seed), by the experiment's definition
(``experiment.metrics.sequence_metrics``: a true target paired by GOSPA with an estimate
whose label differs from its last one), when each target is localised as well as
``et.track`` localises a lone target (issue 12's switch item, docs/multi-target.md).

Each true track gets ``et.track``'s error vectors from a stretch of one of 8 single-target
sequences (seed 9) at the same SNR, so the errors keep their correlation in time; the
labels are the true identities. A switch here is only two targets close enough that their
estimates pair crosswise. About 1-2 min.

    cd /tmp && PYTHONPATH=/path/to/eittrack-rs/python \
        python /path/to/eittrack-rs/benches/switch_floor.py
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from gospa_floor import error_vectors  # noqa: E402

from eittrack_rs.experiment.config import Config  # noqa: E402
from eittrack_rs.experiment.metrics import sequence_metrics  # noqa: E402
from eittrack_rs.experiment.multi import build_multi_setup, sequence  # noqa: E402

#: The single-target sequences whose errors are drawn (``gospa_floor.error_vectors``).
REPS = 8


def main() -> None:
    cfg = Config(reps=5)
    setup = build_multi_setup(cfg)
    for si in (0, 3, 4):
        err = error_vectors(si, REPS)
        rng = np.random.default_rng(0)
        per_seq, total = [], 0
        for rep in range(cfg.reps):
            sc, _ = sequence(setup, cfg.seed, rep, si)
            pos, ids = sc.truth(setup.forward_mesh.centroids)
            t_len = len(pos)
            # each identity its own stretch of one sequence's errors, starting anywhere
            shift = {}
            for tid in np.unique(sc.ids[sc.ids >= 0]):
                shift[int(tid)] = (int(rng.integers(REPS)), int(rng.integers(t_len)))
            est = [
                p + np.array([err[shift[int(i)][0], (t + shift[int(i)][1]) % t_len] for i in d])
                if len(d)
                else p
                for t, (p, d) in enumerate(zip(pos, ids))
            ]
            m = sequence_metrics(pos, ids, est, ids)
            per_seq.append(m.switches_per_100)
            total += m.switches
        mean_err = np.linalg.norm(err, axis=-1).mean()
        print(
            f"{cfg.snrs[si]:.0f} dB (et.track's mean error {mean_err:.4f}): {total} switches "
            f"in {cfg.reps} sequences, {np.mean(per_seq):.3f} per track per 100 frames "
            f"(per sequence {', '.join(f'{x:.2f}' for x in per_seq)})"
        )


if __name__ == "__main__":
    main()
