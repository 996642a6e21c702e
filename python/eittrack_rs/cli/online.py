"""``eittrack track - --online``: frames from standard input, one position line per frame.

Output (stdout): the header ``frame,x,y,element``, then one line per frame as soon as its
estimate exists, flushed: the frame index (counting frames, not input lines), the estimate
in unit-disk coordinates (6 decimals) and the state's element index. With ``--lag L`` the
line for frame ``t - L`` is printed when frame ``t`` arrives (fixed-lag smoothing) and the
last ``L`` at the end of input; with ``L = 0`` (default) each line is the filtered estimate
of the frame just read.

A malformed line (wrong width, a field that is not a finite number) stops the command: the
estimates of every frame before it are printed (the window is flushed), then one error line
naming the input line goes to stderr and the exit status is 1. Skipping it would silently
renumber the frames and hide a broken acquisition (a truncated write, a changed channel
order) from the program reading the positions; a consumer that wants to go on restarts the
tracker. Blank lines and ``#`` comments are skipped. Ctrl-C ends it like the end of input
(the window flushed), with exit status 130.

The tracker (:func:`online_tracker`) is the likelihood ``OnlineTracker`` calibrated on the
recorded frames of ``--calibration`` (et.track's choices for them; the positions are
posterior means), else the paper-emission ``OnlineTracker`` on the model mesh. With
``--max-targets K`` (and ``--calibration``, which it needs) it is ``OnlineMultiTracker``
calibrated on those frames (``track_multi``'s choices for them), and the output is
``frame,track,x,y``: one line per target found in the frame (``track`` its identity), or one
line ``frame,,,`` for a frame without any, so that every frame is answered.
"""

from __future__ import annotations

import os
import sys

import numpy as np

from ..io import calibrate, eidors_adjacent_slots
from ..io.calibration import relative_change
from ..io.files import (
    N_ELECTRODES,
    N_SLOTS,
    parse_csv_line,
    read_reference,
    read_rows,
    to_protocol,
)


class _Stream:
    """Frame lines to difference data. The first frame goes through the readers' and
    ``calibrate``'s checks; the others, of the same width, only through the arithmetic and
    one finiteness test (a failing frame is sent back through the checks for their message),
    so that a frame costs little more than its parsing."""

    def __init__(self, ref, fwd, part: str):
        self.ref, self.part = ref, part
        self.protocol = fwd.protocol  # what calibrate checks the width against
        self._v0 = fwd.solve(1.0)
        self._rr = np.real(ref.frame) if part == "real" else np.abs(ref.frame)
        self.width = None  # of the first frame; every later frame must match it
        self._keep = None

    def solve(self, sigma0):  # the forward model as calibrate sees it: v0 solved once
        return self._v0

    def __call__(self, row: np.ndarray, where: str) -> np.ndarray:
        if self.width is None:
            f = to_protocol(row, where, rows_are_frames=True)[0]
            self.width = row.size
            self._keep = eidors_adjacent_slots(N_ELECTRODES) if row.size == N_SLOTS else slice(None)
            return calibrate(f, self.ref.frame, self, part=self.part)
        if row.size != self.width:
            raise ValueError(f"{where}: {row.size} values; the first frame has {self.width}")
        f = row[self._keep]
        if not np.isfinite(f).all():
            to_protocol(row, where, rows_are_frames=True)  # raises, naming the channel
        return relative_change(f if self.part == "real" else np.abs(f), self._rr, self._v0)


def online_tracker(args, mesh, protocol, fwd, ref):
    """The tracker behind ``--online``: with ``--calibration``, the likelihood
    ``OnlineTracker`` (automatic state mesh), or with ``--max-targets`` the
    ``OnlineMultiTracker``, calibrated on those frames, calibrated against the stream's
    reference; otherwise the paper-emission ``OnlineTracker``."""
    from ..model.reconstruction import DEFAULT_LAM
    from ..track import OnlineMultiTracker, OnlineTracker

    if args.calibration is None:
        lam = DEFAULT_LAM if args.lam is None else args.lam
        return OnlineTracker(mesh, protocol=protocol, lag=args.lag, lam=lam, contrast=args.contrast)
    recorded = read_rows(args.calibration, "--calibration")
    y = calibrate(recorded, ref.frame, fwd, part=args.part)
    if args.max_targets is not None:
        multi = OnlineMultiTracker(
            mesh,
            max_targets=args.max_targets,
            lag=args.lag,
            protocol=protocol,
            contrast=args.contrast,
        )
        multi.calibrate(y)
        return multi
    tracker = OnlineTracker(
        mesh,
        protocol=protocol,
        lag=args.lag,
        contrast=args.contrast,
        emission="likelihood",
        estimate="posterior_mean",
        errors=args.errors,
    )
    return tracker.calibrate(y)


def _line(e) -> str:
    return f"{e.frame},{e.center[0]:.6f},{e.center[1]:.6f},{e.state}\n"


def _multi_lines(e) -> str:
    """An ``OnlineMultiTracker`` estimate (frame, centers, labels) as its output lines."""
    frame, centers, labels = e
    if len(labels) == 0:
        return f"{frame},,,\n"
    return "".join(
        f"{frame},{lab},{x:.6f},{y:.6f}\n" for lab, (x, y) in zip(labels.tolist(), centers)
    )


def run_online(args, mesh, protocol, fwd, stdin=None, stdout=None) -> int:
    stdin = sys.stdin if stdin is None else stdin
    stdout = sys.stdout if stdout is None else stdout
    ref = read_reference(args.reference)
    ref.check_divisible(args.part)
    stream = _Stream(ref, fwd, args.part)
    tracker = online_tracker(args, mesh, protocol, fwd, ref)
    if args.max_targets is None:
        header, lines = "frame,x,y,element", _line

        def estimate(y):
            return tracker.update(y)[1]
    else:
        header, lines, estimate = "frame,track,x,y", _multi_lines, tracker.update
    try:
        stdout.write(header + "\n")
        stdout.flush()
        try:
            for n, text in enumerate(stdin, start=1):
                row = parse_csv_line(text, f"stdin line {n}")
                if row is None:
                    continue
                smoothed = estimate(stream(row, f"stdin line {n}"))
                if smoothed is not None:
                    stdout.write(lines(smoothed))
                    stdout.flush()
        finally:
            for e in tracker.flush():
                stdout.write(lines(e))
            stdout.flush()
    except KeyboardInterrupt:
        return 130  # stopped by the user (Ctrl-C): the window was flushed, as at end of input
    except BrokenPipeError:
        # The reader went away (e.g. `| head`): stop quietly, as a filter does, and keep
        # Python's exit-time flush from failing on the closed pipe.
        os.dup2(os.open(os.devnull, os.O_WRONLY), stdout.fileno())
        return 0
    return 0
