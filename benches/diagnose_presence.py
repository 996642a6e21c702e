"""Where ``track_multi``'s spurious second targets come from (docs/multi-target.md,
"Presence by the marginal posterior"): the evidence a spare track slot sees beside the
targets the other slots hold, with the others at their decoded paths and at the true
targets' nearest states (an oracle).

- single: the two single-target sequences of eval_multi_loc.py (seed 9, reps 0-1) at 20 dB:
  the spare slot's marginal presence (P(present) > 1/2), and the calibration statistic
  log sum_i pi_i LR_t(i) per frame (LR the likelihood ratio of one more target on state i
  against none, pi the walk's stationary distribution; for a calibrated likelihood its mean
  over frames without a second target is at most 0, by Jensen: E[sum pi LR] = 1);
- scenario: reps 0-4 of the multi scenario at 100 dB: the decoded over-count against a
  spare slot's presence (Viterbi and marginal) given the true targets' nearest states.

    cd /tmp && PYTHONPATH=/path/to/eittrack-rs/python python \\
        /path/to/eittrack-rs/benches/diagnose_presence.py [single] [scenario]
"""

from __future__ import annotations

import os
import sys

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from scipy.special import logsumexp  # noqa: E402

from eittrack_rs import _core  # noqa: E402
from eittrack_rs.experiment.config import Config  # noqa: E402
from eittrack_rs.experiment.multi import build_multi_setup, sequence  # noqa: E402
from eittrack_rs.experiment.setup import build_setup  # noqa: E402
from eittrack_rs.experiment.simulation import noise_seeds, simulate_frames, simulate_paths  # noqa: E402
from eittrack_rs.track import multi  # noqa: E402


def nearest_states(model, points: np.ndarray) -> np.ndarray:
    return ((model.centroids[None] - points[:, None]) ** 2).sum(-1).argmin(axis=1)


def chain(model, step: float):
    walk = _core.Transition.gaussian(model.state_mesh, float(step), multi.CUTOFF)
    trans, log_prior = multi.birth_death_transition(walk, multi.BIRTH, multi.DEATH)
    return trans, log_prior, np.log(np.asarray(walk.stationary()))


def spare(model, y, r, others):
    """A spare slot's emissions given ``others`` (T, K - 1), its marginal presence and the
    per-frame calibration statistic."""
    em = multi.SlotEmissions(
        y, model, r.noise_var, r.mismatch_ratio, r.mismatch_dof, r.amplitude_prior, r.ridge_variance
    )
    le = em(others)
    trans, log_prior, log_pi = chain(model, r.step)
    gamma, _ = _core.forward_backward(le, trans, log_prior)
    with np.errstate(divide="ignore", invalid="ignore"):
        stat = logsumexp(le[:, 1:] - le[:, [0]] + log_pi[None], axis=1)
    return le, gamma[:, 0] < 0.5, stat, trans, log_prior


def single(msetup) -> None:
    model = msetup.model
    cfg = Config(reps=2, seed=9)
    s = build_setup(cfg)
    paths = simulate_paths(s, cfg, cfg.seed, cfg.reps)
    ys = simulate_frames(s, paths, cfg.snrs[4], noise_seeds(cfg.seed, cfg.reps, 4))
    for rep in range(cfg.reps):
        y = ys[rep]
        truth = s.forward_mesh.centroids[paths[rep]]
        r = multi.track_multi(y, None, model=model)
        main = r.states[np.argmax((r.states >= 0).sum(axis=1))]
        for name, first in (("decoded state", main), ("true state", nearest_states(model, truth))):
            others = np.stack([first, np.full_like(first, -1)], axis=1)
            _, present, stat, _, _ = spare(model, y, r, others)
            print(
                f"single 20 dB rep {rep}, the target at its {name}: spare slot present "
                f"(marginal) in {present.mean():.3f} of the frames; log sum pi LR mean "
                f"{stat.mean():.2f}, median {np.median(stat):.2f}",
                flush=True,
            )


def scenario(msetup) -> None:
    model, cfg = msetup.model, Config(reps=5)
    setup = build_multi_setup(cfg)
    for rep in range(cfg.reps):
        sc, y = sequence(setup, cfg.seed, rep, 0)
        pos, _ = sc.truth(setup.forward_mesh.centroids)
        n_true = np.array([len(p) for p in pos])
        r = multi.track_multi(y, None, model=model)
        others = np.full((len(y), 2), -1, dtype=np.int64)
        room = n_true <= 2  # frames with a spare slot
        for t in np.flatnonzero(room & (n_true > 0)):
            others[t, : n_true[t]] = nearest_states(model, pos[t])
        le, present, _, trans, log_prior = spare(model, y, r, others)
        le[~room, 1:] = -np.inf
        path, _ = _core.viterbi(le, trans, log_prior)
        gamma, _ = _core.forward_backward(le, trans, log_prior)
        print(
            f"scenario 100 dB rep {rep}: decoded over-count {np.sum(r.counts > n_true)} frames; "
            f"a spare slot beside the true targets' states present in {np.sum(path > 0)} "
            f"(Viterbi) / {np.sum(gamma[:, 0] < 0.5)} (marginal) of {room.sum()} frames",
            flush=True,
        )


def main() -> None:
    parts = sys.argv[1:] or ["single", "scenario"]
    msetup = build_multi_setup(Config(reps=3))
    if "single" in parts:
        single(msetup)
    if "scenario" in parts:
        scenario(msetup)


if __name__ == "__main__":
    main()
