"""What ``et.track_multi``'s identity switches and count errors are, on a fixed evaluation set
(reps 0-2 of the multi scenario at 100 and 40 dB, 500 frames; docs/multi-target.md,
"Diagnosis"). Per sequence: GOSPA, count right, frames over- and under-counted, and each
switch (``experiment.metrics.sequence_metrics``'s definition) by kind:

- extra: the frame has more estimates than targets (a spurious one took the GOSPA pair);
- fewer: fewer estimates than targets (a miss or a merge);
- new: the estimate's label first appeared after the target's last assignment (a re-birth
  with a new identity);
- swap: the label was last assigned to another target, with the count right (two tracks
  exchanged targets, or their estimates lie crosswise);
- other: the rest (the label returns to the target after an excursion).

    cd /tmp && PYTHONPATH=/work/wt/multi/python python /work/wt/multi/benches/diagnose_multi.py
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from eittrack_rs.experiment.config import Config  # noqa: E402
from eittrack_rs.experiment.metrics import gospa, sequence_metrics  # noqa: E402
from eittrack_rs.experiment.multi import build_multi_setup, sequence  # noqa: E402
from eittrack_rs.track.multi import track_multi  # noqa: E402

KINDS = ("extra", "fewer", "new", "swap", "other")


def switch_kinds(truth_pos, truth_ids, centers, labels) -> dict:
    """Counts of the switches by kind (module docstring)."""
    kinds = dict.fromkeys(KINDS, 0)
    last, last_frame, owner, first_seen = {}, {}, {}, {}
    for t, (pos, ids, labs) in enumerate(zip(truth_pos, truth_ids, labels)):
        for lab in labs:
            first_seen.setdefault(int(lab), t)
        for i, j in gospa(pos, centers[t]).pairs:
            tid, lab = int(ids[i]), int(labs[j])
            if tid in last and last[tid] != lab:
                if len(labs) > len(pos):
                    kinds["extra"] += 1
                elif len(labs) < len(pos):
                    kinds["fewer"] += 1
                elif first_seen[lab] >= last_frame[tid]:
                    kinds["new"] += 1
                elif owner.get(lab, tid) != tid:
                    kinds["swap"] += 1
                else:
                    kinds["other"] += 1
            last[tid], last_frame[tid], owner[lab] = lab, t, tid
    return kinds


def main() -> None:
    cfg = Config(reps=3)
    setup = build_multi_setup(cfg)
    for si in (0, 3):
        total = dict.fromkeys(KINDS, 0)
        rows = []
        for rep in range(cfg.reps):
            sc, y = sequence(setup, cfg.seed, rep, si)
            pos, ids = sc.truth(setup.forward_mesh.centroids)
            r = track_multi(y, None, max_targets=3, model=setup.model)
            m = sequence_metrics(pos, ids, r.centers, r.labels)
            over = sum(len(c) > len(p) for c, p in zip(r.centers, pos))
            under = sum(len(c) < len(p) for c, p in zip(r.centers, pos))
            kinds = switch_kinds(pos, ids, r.centers, r.labels)
            for k, v in kinds.items():
                total[k] += v
            rows.append((m.gospa, m.count_right, m.switches, m.switches_per_100, over, under))
            print(
                f"{cfg.snrs[si]:.0f} dB rep {rep}: GOSPA {m.gospa:.4f}, count right "
                f"{m.count_right:.3f}, over {over}, under {under} frames, {m.switches} switches "
                f"({m.switches_per_100:.2f} per track per 100 frames) {kinds}, step {r.step:.3f}"
            )
        a = np.array(rows)
        print(
            f"{cfg.snrs[si]:.0f} dB: GOSPA {a[:, 0].mean():.4f}, count right {a[:, 1].mean():.3f}, "
            f"over {a[:, 4].sum():.0f}, under {a[:, 5].sum():.0f}, switches {a[:, 2].sum():.0f} "
            f"({a[:, 3].mean():.2f}) {total}"
        )


if __name__ == "__main__":
    main()
