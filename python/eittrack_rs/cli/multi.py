"""``eittrack track --max-targets K``: several targets with ``et.track_multi``.

``positions.csv`` has one row per target per frame, ``frame,track,x,y,radius,angle_rad``:
``track`` is the target's identity (it stays with a target from frame to frame), the angle is
not unwrapped (an identity may be absent for a while); a frame where no target is found has
no row. ``trajectory.png`` draws each identity's track in its own colour.
"""

from __future__ import annotations

import os

import numpy as np


def multi_rows(res) -> np.ndarray:
    """(n, 6) rows ``frame, track, x, y, radius, angle`` of a ``MultiTrackResult``."""
    rows = [
        (t, label, x, y)
        for t, (labels, centers) in enumerate(zip(res.labels, res.centers))
        for label, (x, y) in zip(labels, np.asarray(centers).reshape(-1, 2))
    ]
    r = np.array(rows, dtype=float).reshape(-1, 4)
    return np.column_stack([r, np.hypot(r[:, 2], r[:, 3]), np.arctan2(r[:, 3], r[:, 2])])


def write_multi(args, y, mesh, protocol) -> int:
    from ..plots import tracks_figure
    from ..track.multi import track_multi
    from .output import staged_output

    res = track_multi(
        y,
        mesh,
        max_targets=args.max_targets,
        protocol=protocol,
        contrast=args.contrast,
        presence=args.presence or "marginal",
    )
    rows = multi_rows(res)
    tracks = {f"track {int(k)}": rows[rows[:, 1] == k][:, 2:4] for k in np.unique(rows[:, 1])}
    with staged_output(args.out, args.force) as stage:
        np.savetxt(
            os.path.join(stage, "positions.csv"),
            rows,
            delimiter=",",
            header="frame,track,x,y,radius,angle_rad",
            comments="",
            fmt=["%d", "%d", "%.6f", "%.6f", "%.6f", "%.6f"],
        )
        tracks_figure(
            mesh,
            tracks,
            os.path.join(stage, "trajectory.png"),
            title=f"up to {args.max_targets} targets",
        )
    counts = np.asarray(res.counts)
    print(
        f"{len(counts)} frames tracked with track_multi (up to {args.max_targets} "
        f"{args.contrast} targets): {len(tracks)} track(s), {counts.mean():.2f} targets per "
        f"frame on average; wrote {os.path.join(args.out, 'positions.csv')} and "
        f"{os.path.join(args.out, 'trajectory.png')}"
    )
    return 0
