"""End-to-end benchmark of the paper's experiment: eittrack_rs vs the two references, one run.

* ours: ``eittrack_rs.experiment.run(Config())``, the full default run (100 repetitions x
  500 frames x 5 SNRs, methods jac, kf, hmm, setup included), ``--repeat`` times; its stage
  timings (``Results.timings``) are printed for the fastest run.
* numpy reference: ``reference_experiment.run_numpy_reference`` on the same configuration,
  with its setup (own FEM dictionary and Jacobian, normally cached) timed on a cold cache.
* pyEIT reference: ``reference_experiment.run_pyeit_reference`` (pyEIT solve per frame,
  pyEIT JAC, full Kalman recursion, hmmlearn) on ``--pyeit-reps`` repetitions, extrapolated
  linearly to the full run: t = t_fixed + (t_run - t_fixed) * reps / pyeit_reps, t_fixed
  measured as a 1-repetition, 2-frame run (its setup: meshes, JAC set-up, adjacency).

BLAS is pinned to ``--blas-threads`` (default 1, as reference_experiment.py does: the
references' many small products crawl with oversubscribed threads). The three use different
noise generators (ours draws in Rust), so mean MAEs agree statistically, not exactly; the two
references share one RNG layout, so their common repetitions must agree exactly.

    /tmp/venv/bin/python benches/bench_experiment.py
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

from eittrack_rs import __version__
from eittrack_rs.experiment import Config, run

sys.path.insert(0, str(Path(__file__).resolve().parent))
import reference_experiment as ref  # noqa: E402


def load():
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--reps", type=int, default=100)
    ap.add_argument("--frames", type=int, default=500)
    ap.add_argument("--repeat", type=int, default=3, help="runs of ours (fastest reported)")
    ap.add_argument("--pyeit-reps", type=int, default=2, help="0: skip the pyEIT reference")
    ap.add_argument("--skip-numpy", action="store_true")
    ap.add_argument("--blas-threads", type=int, default=1, help="0: BLAS default")
    a = ap.parse_args(argv)
    if a.blas_threads > 0:
        from threadpoolctl import threadpool_limits

        threadpool_limits(a.blas_threads)
    cfg = Config(reps=a.reps, frames=a.frames)
    snrs, methods = tuple(cfg.snrs), tuple(cfg.methods)
    print(
        f"eittrack_rs {__version__}; {cfg.reps} reps x {cfg.frames} frames x {len(snrs)} SNRs, "
        f"methods {','.join(methods)}, lam={cfg.lam:g}; BLAS threads "
        f"{a.blas_threads or 'default'}; load average {load()}"
    )

    # ours
    walls, best = [], None
    for _ in range(a.repeat):
        t0 = time.perf_counter()
        res = run(Config(reps=a.reps, frames=a.frames))
        walls.append(time.perf_counter() - t0)
        if best is None or walls[-1] <= min(walls):
            best = res
    t_ours = min(walls)
    ours = {(m, s): best.mae(m, s, "paper") for m in methods for s in snrs}
    print(f"\nours: runs {', '.join(f'{w:.3f}' for w in walls)} s (first is cold); fastest:")
    for k, v in best.timings.items():
        print(f"  {k:<44} {v:8.3f} s")
    parts = ", ".join(f"{k} {v:.3f}" for k, v in best.thread_seconds.items())
    print(f"  inside the fused pass, thread-seconds: {parts}")
    print(f"  (the Kalman gains overlap the forward mesh)   load average {load()}")

    results = {"ours": ours}
    times = {"ours": t_ours}
    if not a.skip_numpy:
        ref._CACHE.clear()
        t0 = time.perf_counter()
        ref._numpy_model(cfg.mesh_seed)
        t_setup = time.perf_counter() - t0
        t0 = time.perf_counter()
        results["numpy"] = ref.run_numpy_reference(
            cfg.reps, cfg.frames, snrs, cfg.lam, cfg.seed, methods
        )
        t_run = time.perf_counter() - t0
        times["numpy"] = t_setup + t_run
        print(
            f"\nnumpy reference: setup (dictionary, Jacobian) {t_setup:.3f} s + run "
            f"{t_run:.3f} s = {times['numpy']:.3f} s   load average {load()}"
        )
    if a.pyeit_reps > 0:
        t0 = time.perf_counter()
        ref.run_pyeit_reference(1, 2, snrs, cfg.lam, cfg.seed, methods)
        t_fixed = time.perf_counter() - t0
        t0 = time.perf_counter()
        pye = ref.run_pyeit_reference(a.pyeit_reps, cfg.frames, snrs, cfg.lam, cfg.seed, methods)
        t_run = time.perf_counter() - t0
        results["pyeit"] = pye
        times["pyeit"] = t_fixed + (t_run - t_fixed) * cfg.reps / a.pyeit_reps
        print(
            f"\npyEIT reference: {a.pyeit_reps} reps {t_run:.2f} s, fixed cost {t_fixed:.2f} s "
            f"-> {times['pyeit']:.1f} s extrapolated to {cfg.reps} reps   load average {load()}"
        )
        if "numpy" in results:
            diff = max(np.max(np.abs(pye[k] - results["numpy"][k][: a.pyeit_reps])) for k in pye)
            print(f"  pyEIT vs numpy reference on their common reps: max |dMAE| {diff:.2e}")

    print("\nwall time of the whole run (setup included)")
    for name, t in times.items():
        print(f"  {name:<6} {t:9.3f} s   {t / t_ours:8.1f}x ours")

    names = list(results)
    print(
        f"\nmean MAE over repetitions (pyEIT: its {a.pyeit_reps} reps only); ours +- standard error"
    )
    print(f"{'method':>6} {'snr':>5} " + " ".join(f"{n:>17}" for n in names))
    for m in methods:
        for s in snrs:
            cells = []
            for n in names:
                v = results[n][(m, s)]
                if n == "ours":
                    cells.append(f"{v.mean():8.4f} +- {v.std(ddof=1) / np.sqrt(v.size):.4f}")
                else:
                    cells.append(f"{v.mean():17.4f}")
            print(f"{m:>6} {s:5g} " + " ".join(f"{c:>17}" for c in cells))


if __name__ == "__main__":
    main()
