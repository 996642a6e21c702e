"""The experiment on Dask against in-process: wall times, speed-up, and where the rest goes.

    PYTHONPATH=python python benches/bench_dask.py --reps 100 --frames 500 \
        --methods hmm-likelihood --workers 1,2

Runs the experiment in-process (Rust's threads on every core), then on a local cluster of
each size in ``--workers`` (single-threaded worker processes), checks that the rows are
identical, and reports: the cluster's start, the run's wall time, the compute summed over
tasks, the setup each worker rebuilt, and Dask's own cost per task (a no-op task's round
trip, measured on the same cluster). Prints a markdown table and the load average.
"""

from __future__ import annotations

import argparse
import os
import time

from eittrack_rs import experiment as ex
from eittrack_rs.experiment.cells import SETUP_KEY
from eittrack_rs.experiment.distributed import connect


def _noop(x):
    return x


def per_task_overhead(client, n: int = 500) -> float:
    """Seconds per no-op task, submitted as a batch and gathered (Dask's own cost)."""
    client.gather(client.map(_noop, range(50), pure=False))  # warm the workers
    t0 = time.perf_counter()
    client.gather(client.map(_noop, range(n), pure=False))
    return (time.perf_counter() - t0) / n


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--reps", type=int, default=100)
    p.add_argument("--frames", type=int, default=500)
    p.add_argument("--snr", default="100,80,60,40,20")
    p.add_argument("--methods", default="hmm-likelihood")
    p.add_argument("--workers", default="1,2")
    p.add_argument("--chunk-size", type=int, default=None)
    a = p.parse_args()
    cfg = ex.Config(
        reps=a.reps,
        frames=a.frames,
        snrs=tuple(float(s) for s in a.snr.split(",")),
        methods=tuple(a.methods.split(",")),
    )
    print(f"config: {a.reps} reps x {a.frames} frames, SNRs {a.snr}, methods {a.methods}")
    print(f"load average before: {os.getloadavg()}")
    t0 = time.perf_counter()
    here = ex.run(cfg, chunk_size=a.chunk_size)
    t_here = time.perf_counter() - t0
    print(f"in-process: {t_here:.1f} s ({here.tasks.tasks} tasks), load {os.getloadavg()}")
    rows = [("in-process", "-", f"{t_here:.1f}", "-", f"{here.tasks.busy_seconds:.1f}", "-", "-")]
    for n in (int(w) for w in a.workers.split(",")):
        t0 = time.perf_counter()
        with connect(workers=n) as client:
            t1 = time.perf_counter()
            res = ex.run(cfg, client, chunk_size=a.chunk_size)
            t2 = time.perf_counter()
            overhead = per_task_overhead(client)
        assert res.rows == here.rows, "rows differ from the in-process run"
        setup = res.timings.get(SETUP_KEY, 0.0)
        print(
            f"{n} workers: start {t1 - t0:.1f} s, run {t2 - t1:.1f} s, compute "
            f"{res.tasks.busy_seconds:.1f} s over {res.tasks.tasks} tasks (setup on the "
            f"workers {setup:.1f} s), {overhead * 1e3:.2f} ms per no-op task, load "
            f"{os.getloadavg()}"
        )
        rows.append(
            (
                f"--workers {n}",
                f"{t1 - t0:.1f}",
                f"{t2 - t1:.1f}",
                f"{res.tasks.tasks}",
                f"{res.tasks.busy_seconds:.1f}",
                f"{setup:.1f}",
                f"{overhead * 1e3:.2f}",
            )
        )
    print()
    print(
        "| run | cluster start (s) | run (s) | tasks | compute summed (s) | setup on workers (s) "
        "| Dask per no-op task (ms) |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print("| " + " | ".join(r) + " |")
    print(f"\nrows identical to the in-process run: yes; load average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
