"""The track slots' labelling (docs/multi-target.md, "Labelling"): which slot holds which of a
frame's targets, and which identity a slot's stretch of presence carries on.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

#: The longest gap (frames) over which a track's identity is carried on.
STITCH_GAP = 10
#: Log-probability standing for an impossible move in :func:`relabel`'s matching.
IMPOSSIBLE = -1e6


def relabel(states: np.ndarray, transition) -> np.ndarray:
    """The track slots' states (K, T) with each frame's set of states handed to the slots in
    the order the prior likes best. The likelihood of a frame depends on the set of its
    targets only, not on which slot holds which, so the posterior of the slots' paths is
    maximised over the labellings by the prior alone; it is a sum over consecutive frames
    of sum_a log P(x_t[q_t(a)] | x_{t-1}[a]) in the matching q_t of frame t - 1's entries to
    frame t's, and the q_t are free, so the best labelling is the best matching of each
    pair of frames (Hungarian method), composed along the sequence. The coordinate ascent
    cannot find it itself: two slots that took each other's targets at a crossing (or a
    slot that died where another is born) each cannot move alone, the other's target
    being closed to it. ``transition``: the (M + 1)-state chain of
    ``track.multi.birth_death_transition`` as a scipy sparse matrix or a dense array (to,
    from)."""
    k, t = states.shape
    if k < 2 or t < 2:
        return states
    # log P(frame t's entry b | frame t - 1's entry a), (T - 1, K, K); 0 -> a large
    # penalty, not -inf: the current labelling is feasible, so the best one is too.
    frm = np.repeat(states[:, :-1].T[:, :, None] + 1, k, axis=2)
    to = np.repeat(states[:, 1:].T[:, None, :] + 1, k, axis=1)
    p = np.asarray(transition[to.ravel(), frm.ravel()]).reshape(frm.shape)
    with np.errstate(divide="ignore"):
        logp = np.maximum(np.log(p), IMPOSSIBLE)
    out = np.empty_like(states)
    perm = np.arange(k)  # slot j holds entry perm[j] of the current frame
    out[:, 0] = states[:, 0]
    for ti in range(1, t):
        rows, cols = linear_sum_assignment(logp[ti - 1], maximize=True)
        q = np.empty(k, dtype=np.int64)
        q[rows] = cols
        perm = q[perm]
        out[:, ti] = states[perm, ti]
    return out


def identities(states: np.ndarray, centroids: np.ndarray, reach: float) -> np.ndarray:
    """(K, T) identity per slot and frame (-1 absent). A slot's stretch of presence is one
    identity; a stretch born at frame t continues an identity that ended (in any slot) at
    most ``STITCH_GAP`` frames before, within ``reach`` sqrt(gap): under the prior a short
    gap is far likelier a missed detection or a hand-over between slots (which the
    coordinate ascent cannot undo) than a death and a birth nearby. Pairs are matched by
    the Hungarian method."""
    k, t = states.shape
    ident = np.full((k, t), -1, dtype=np.int64)
    ended: dict = {}  # identity -> (last frame, element)
    nxt = 0
    for ti in range(t):
        prev = states[:, ti - 1] if ti else np.full(k, -1)
        cur = states[:, ti]
        for j in np.flatnonzero((cur >= 0) & (prev >= 0)):
            ident[j, ti] = ident[j, ti - 1]
        for j in np.flatnonzero((cur < 0) & (prev >= 0)):
            ended[int(ident[j, ti - 1])] = (ti - 1, int(prev[j]))
        ended = {i: v for i, v in ended.items() if ti - v[0] <= STITCH_GAP}
        born = np.flatnonzero((cur >= 0) & (prev < 0))
        if born.size and ended:
            ids = list(ended)
            gap = np.array([ti - ended[i][0] for i in ids])
            last = centroids[[ended[i][1] for i in ids]]
            d = np.linalg.norm(centroids[cur[born]][:, None] - last[None], axis=-1)
            d = d / np.sqrt(gap)[None]
            for a, b in zip(*linear_sum_assignment(d)):
                if d[a, b] <= reach:
                    ident[born[a], ti] = ids[b]
                    del ended[ids[b]]
        for j in born:
            if ident[j, ti] < 0:
                ident[j, ti] = nxt
                nxt += 1
    return ident
