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
tracker. Blank lines and ``#`` comments are skipped.
"""

from __future__ import annotations

import os
import sys


class _FixedModel:
    """The forward model seen by ``calibrate``: its empty-surface voltages solved once, so
    that each frame costs the calibration's arithmetic only."""

    def __init__(self, fwd):
        self.protocol = fwd.protocol
        self._v0 = fwd.solve(1.0)

    def solve(self, sigma0):
        return self._v0


def online_tracker(args, mesh, protocol):
    """The tracker behind ``--online``: the paper-emission ``OnlineTracker`` for both
    ``--method track`` and ``hmm`` until the likelihood ``OnlineTracker`` can set itself up
    (automatic state mesh, ``calibrate(frames)``) from what a pipe offers."""
    from ..model.reconstruction import DEFAULT_LAM
    from ..track import OnlineTracker

    lam = DEFAULT_LAM if args.lam is None else args.lam
    return OnlineTracker(
        mesh, protocol=protocol, lag=args.lag, lam=lam, contrast=args.contrast
    )


def _line(e) -> str:
    return f"{e.frame},{e.center[0]:.6f},{e.center[1]:.6f},{e.state}\n"


def run_online(args, mesh, protocol, fwd, stdin=None, stdout=None) -> int:
    from ..io import calibrate
    from ..io.files import parse_csv_line, read_reference, to_protocol

    stdin = sys.stdin if stdin is None else stdin
    stdout = sys.stdout if stdout is None else stdout
    ref = read_reference(args.reference)
    ref.check_divisible(args.part)
    model = _FixedModel(fwd)
    tracker = online_tracker(args, mesh, protocol)
    width = None  # of the first frame; every later frame must match it
    try:
        stdout.write("frame,x,y,element\n")
        stdout.flush()
        try:
            for n, text in enumerate(stdin, start=1):
                where = f"stdin line {n}"
                row = parse_csv_line(text, where)
                if row is None:
                    continue
                if width is not None and row.size != width:
                    raise ValueError(f"{where}: {row.size} values; the first frame has {width}")
                width = row.size
                f = to_protocol(row, where, rows_are_frames=True)[0]
                _, smoothed = tracker.update(calibrate(f, ref.frame, model, part=args.part))
                if smoothed is not None:
                    stdout.write(_line(smoothed))
                    stdout.flush()
        finally:
            for e in tracker.flush():
                stdout.write(_line(e))
            stdout.flush()
    except BrokenPipeError:
        # The reader went away (e.g. `| head`): stop quietly, as a filter does, and keep
        # Python's exit-time flush from failing on the closed pipe.
        os.dup2(os.open(os.devnull, os.O_WRONLY), stdout.fileno())
        return 0
    return 0
