"""A floor under ``et.track_multi``'s GOSPA at 20 dB (issue 12): the mean GOSPA of the multi
scenario's frames (reps 0-4, the experiment's seed) if every frame's count were right and each
target were localised as well as ``et.track`` localises a lone target at 20 dB (errors drawn
from its per-frame errors on 8 single-target sequences, seed 9; capped at c = 0.3 as GOSPA
caps them). With several targets in a frame each is localised worse than alone, so a tracker's
real floor is above this. About 1 min.

    cd /tmp && PYTHONPATH=/path/to/eittrack-rs/python \
        python /path/to/eittrack-rs/benches/gospa_floor.py
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

import eittrack_rs as et  # noqa: E402
from eittrack_rs.experiment.config import Config  # noqa: E402
from eittrack_rs.experiment.multi import build_multi_setup, sequence  # noqa: E402
from eittrack_rs.experiment.setup import build_setup  # noqa: E402
from eittrack_rs.experiment.simulation import noise_seeds, simulate_frames, simulate_paths  # noqa: E402

SNR_INDEX = 4  # 20 dB
C = 0.3


def error_vectors(snr_index: int, reps: int = 8) -> np.ndarray:
    """(reps, T, 2) ``et.track``'s error vectors on single-target sequences of the
    experiment (seed 9) at SNR ``snr_index``; ``benches/switch_floor.py`` uses them too."""
    cfg = Config(reps=reps, seed=9)
    s = build_setup(cfg)
    paths = simulate_paths(s, cfg, cfg.seed, reps)
    ys = simulate_frames(s, paths, cfg.snrs[snr_index], noise_seeds(cfg.seed, reps, snr_index))
    truth = s.forward_mesh.centroids[paths]
    return np.stack([et.track(ys[r], s.inverse_mesh).centers - truth[r] for r in range(reps)])


def main() -> None:
    err = np.linalg.norm(error_vectors(SNR_INDEX), axis=-1).ravel()
    print(f"et.track, one target at 20 dB: mean error {err.mean():.4f} over {err.size} frames")
    cfg = Config(reps=5)
    setup = build_multi_setup(cfg)
    rng = np.random.default_rng(0)
    per_frame = []
    for rep in range(cfg.reps):
        sc, _ = sequence(setup, cfg.seed, rep, SNR_INDEX)
        pos, _ = sc.truth(setup.forward_mesh.centroids)
        for p in pos:
            d = np.minimum(rng.choice(err, size=len(p)), C)
            per_frame.append(np.sqrt((d**2).sum()))
    g = np.array(per_frame)
    print(f"{g.size} scenario frames at 20 dB, every count right: mean GOSPA {g.mean():.4f}")


if __name__ == "__main__":
    main()
