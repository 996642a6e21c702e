"""``eittrack track - --online`` through a pipe: frames per second and per-frame latency.

Spawns the command as a user would (``python -m eittrack_rs track - --online``), writes N
IIRC-like frames (256-value CSV lines in the EIDORS layout, a target turning in the model's
disk) into its stdin from one thread and reads the position lines from its stdout in
another. Reports

- throughput: frames written as fast as the pipe takes them, from the first frame written to
  the last position read (the start-up, imports and model, is timed apart, up to the header
  line);
- with ``--rate R``: frames paced at R per second, the latency from writing a frame to reading
  its position line (median, 99th percentile, max), and whether the command kept up.

    python benches/bench_cli_online.py [--frames 20000] [--rate 1000] [--h0 0.1] [--lag 0]
        [--calibrated 500]   # the likelihood tracker, calibrated on the first 500 frames
        [--max-targets 3]    # with --calibrated: the several-target tracker
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np

import eittrack_rs as et
from eittrack_rs.io import eidors_adjacent_slots


def frames(n: int, h0: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(n, 256) absolute frames and the (256,) reference, EIDORS layout, gains of random sign."""
    mesh = et.disk_mesh(16, h0=h0)
    fwd = et.ForwardModel(mesh, et.Protocol.adjacent(16))
    rng = np.random.default_rng(seed)
    angle = np.linspace(0, 6 * np.pi, n)
    pts = 0.45 * np.c_[np.cos(angle), np.sin(angle)]
    d = fwd.dictionary(target=0.05)
    elems = np.argmin(((mesh.centroids[None] - pts[:, None]) ** 2).sum(-1), axis=1)
    v0 = fwd.solve(1.0)
    v = d[elems] + 1e-3 * np.abs(v0).mean() * rng.standard_normal((n, v0.size))
    gain = rng.uniform(0.5, 2, v0.size) * rng.choice([-1.0, 1.0], v0.size)
    slots = eidors_adjacent_slots(16)
    f = np.zeros((n, 256))
    f[:, slots] = gain * v
    r = np.zeros(256)
    r[slots] = gain * v0
    return f, r


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=20000)
    ap.add_argument("--rate", type=float, default=None, help="pace the frames (frames/s)")
    ap.add_argument("--h0", type=float, default=0.1, help="the command's --h0")
    ap.add_argument("--lag", type=int, default=0)
    ap.add_argument(
        "--calibrated",
        type=int,
        default=0,
        metavar="N",
        help="the likelihood tracker, --calibration on the first N frames (default: hmm)",
    )
    ap.add_argument(
        "--max-targets",
        type=int,
        default=None,
        metavar="K",
        help="with --calibrated: OnlineMultiTracker, up to K targets (the frames hold one)",
    )
    args = ap.parse_args(argv)
    if args.max_targets is not None and not args.calibrated:
        ap.error("--max-targets: needs --calibrated N (the tracker's calibration frames)")
    f, r = frames(args.frames, args.h0)
    lines = ["".join(f"{v:.7g}," for v in row)[:-1] + "\n" for row in f]
    with tempfile.TemporaryDirectory() as d:
        ref = os.path.join(d, "ref.csv")
        np.savetxt(ref, r[None], delimiter=",")
        cmd = [sys.executable, "-m", "eittrack_rs", "track", "-", "--online", "--method"]
        cmd += ["hmm", "--contrast", "insulating", "--reference", ref, "--h0", str(args.h0)]
        if args.calibrated:
            cal = os.path.join(d, "cal.csv")
            np.savetxt(cal, f[: args.calibrated], delimiter=",")
            cmd[cmd.index("hmm")] = "track"
            cmd += ["--calibration", cal]
        if args.max_targets is not None:
            cmd += ["--max-targets", str(args.max_targets)]
        cmd += ["--lag", str(args.lag)]
        t_start = time.perf_counter()
        proc = subprocess.Popen(
            cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1
        )
        header = proc.stdout.readline()
        t_ready = time.perf_counter()
        want = "frame,x,y,element" if args.max_targets is None else "frame,track,x,y"
        assert header.strip() == want, header
        sent = np.zeros(len(lines))

        def write():
            t0 = time.perf_counter()
            for k, line in enumerate(lines):
                if args.rate:
                    wait = t0 + k / args.rate - time.perf_counter()
                    if wait > 0:
                        time.sleep(wait)
                sent[k] = time.perf_counter()
                proc.stdin.write(line)
                proc.stdin.flush()
            proc.stdin.close()

        writer = threading.Thread(target=write)
        writer.start()
        # A frame's time: when its first line arrives (several targets: one line each).
        got = np.zeros(len(lines))
        for line in proc.stdout:
            frame = int(line.split(",", 1)[0])
            if got[frame] == 0:
                got[frame] = time.perf_counter()
        n = int((got > 0).sum())
        writer.join()
        proc.wait()
    assert n == len(lines) and proc.returncode == 0, (n, proc.returncode)
    span = got[-1] - sent[0]
    kind = "" if args.max_targets is None else f"; up to {args.max_targets} targets"
    print(f"start-up (imports, model, tracker) {t_ready - t_start:.2f} s; h0 {args.h0}{kind}")
    print(f"{n} frames through the pipe in {span:.3f} s = {n / span:,.0f} frames/s")
    if args.rate:
        print(
            f"paced at {args.rate:g} frames/s: "
            f"{'kept up' if n / span >= 0.99 * args.rate else 'fell behind'}"
        )
    if args.rate and args.lag == 0:  # with a lag, frame t's line waits for frame t + lag
        lat = (got - sent) * 1e3
        print(
            f"latency from writing a frame to reading its line: median "
            f"{np.median(lat):.2f} ms, p99 {np.percentile(lat, 99):.2f} ms, max {lat.max():.2f} ms"
        )
    print(f"load: {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f}")


if __name__ == "__main__":
    main()
