"""Threads benchmark: the default thread setting against ``EITTRACK_NUM_THREADS=1``, one run.

What issue 10 asks the default to show, each figure from this one run:

- ``ForwardModel(mesh, prot).solve(1.0)`` on the skfem-ordered disk of 65,536 elements
  (``skfem.MeshTri.init_circle(7)``: its nodes and elements in skfem's order, 16 point
  electrodes at the boundary nodes nearest pyEIT's electrode angles,
  ``Protocol.opposite_adjacent(16)``) at least 3x faster than scikit-fem + SuperLU on the same
  mesh (assembly + factorisation + the 16 drive patterns' solves, BLAS pinned to 1 thread:
  ``bench_forward.skfem_pipeline``);
- the default no slower (within 10%) than one thread for the forward solve, the dictionary,
  the Jacobian, the experiment (``experiment.run(Config())``) and the Viterbi batch
  (``_core.viterbi_batch``), on an idle machine and with a second CPU-bound process running.

Each (workload, setting) is timed in a fresh interpreter with ``EITTRACK_NUM_THREADS`` set
(or unset, for the default), as the best of ``--repeat`` calls after one warm-up call. The
settings are interleaved: round 1 runs every workload under every setting, then round 2,
and so on (``--rounds``); a figure is the best over the rounds. For the loaded case the
script starts one CPU-bound busy loop (a second Python process spinning) before the rounds
and stops it after. Ratios are default / one thread: below 1.10 passes.

Workloads: ``solve`` and ``jacobian`` on the 65,536-element disk; ``dictionary`` on
``init_circle(5)`` (4,096 elements; 9 column blocks of K^-1) and on the experiment's
293-element forward mesh; ``viterbi_batch`` of 100 sequences x 500 frames on the paper's
153-element inverse mesh (random log-emissions, the neighbour transition); ``experiment``:
``experiment.run(Config())`` (100 reps x 500 frames x 5 SNRs, jac, kf, hmm; setup
included); ``skfem``: the reference above, run under the default setting only.

    /work/venv/bin/python benches/bench_threads.py            # idle and loaded
    /work/venv/bin/python benches/bench_threads.py --load loaded --rounds 2
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ENV = "EITTRACK_NUM_THREADS"
HERE = Path(__file__).resolve().parent
WORKLOADS = (
    "solve",
    "jacobian",
    "dictionary-4096",
    "dictionary-293",
    "viterbi_batch",
    "experiment",
)
#: (label, value of EITTRACK_NUM_THREADS; None: unset)
SETTINGS = (("default", None), ("1 thread", "1"))


def skfem_disk(refine: int):
    """The skfem disk ``init_circle(refine)`` as an et.Mesh (skfem's node and element
    order), with 16 point electrodes at the boundary nodes nearest pyEIT's angles."""
    import numpy as np
    import skfem

    import eittrack_rs as et
    from eittrack_rs.model.mesh import electrode_angles

    m = skfem.MeshTri.init_circle(refine)
    nodes, elements = m.p.T.copy(), m.t.T.astype(np.int64)
    boundary = np.unique(m.facets[:, m.boundary_facets()])
    angle = np.arctan2(nodes[boundary, 1], nodes[boundary, 0])
    electrodes = []
    for a in electrode_angles(16):
        gap = np.abs(np.angle(np.exp(1j * (angle - a))))
        electrodes.append([int(boundary[np.argmin(gap)])])
    return et.Mesh(nodes, elements, electrodes)


def best_time(fn, repeat: int) -> float:
    fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def workload(name: str):
    """The function to time (its inputs built here, untimed) and its repeat count."""
    import numpy as np

    import eittrack_rs as et

    prot = et.Protocol.opposite_adjacent(16)
    if name in ("solve", "jacobian", "skfem"):
        mesh = skfem_disk(7)
        if name == "skfem":
            return skfem_reference(mesh), 5
        fwd = et.ForwardModel(mesh, prot)
        if name == "solve":
            return (lambda: fwd.solve(1.0)), 10
        return (lambda: fwd.jacobian(1.0)), 5
    if name == "dictionary-4096":
        fwd = et.ForwardModel(skfem_disk(5), prot)
        return (lambda: fwd.dictionary(1.0, 1000.0)), 5
    if name == "dictionary-293":
        fwd = et.ForwardModel(et.disk_mesh(16, h0=0.15), prot)
        return (lambda: fwd.dictionary(1.0, 1000.0)), 20
    if name == "viterbi_batch":
        from eittrack_rs import _core
        from eittrack_rs.track.hmm import core_transition

        mesh = et.disk_mesh(16, h0=0.212)
        trans = core_transition(et.transition_matrix(mesh))
        log_pi = np.log(trans.stationary())
        rng = np.random.default_rng(0)
        le = np.log(rng.random((100, 500, mesh.n_elements)))
        return (lambda: _core.viterbi_batch(le, trans, log_pi)), 10
    if name == "experiment":
        from eittrack_rs.experiment import Config, run

        return (lambda: run(Config())), 3
    raise ValueError(f"unknown workload {name!r}")


def skfem_reference(mesh):
    """scikit-fem + SuperLU on ``mesh``: assembly, factorisation, 16 solves, 192 voltages."""
    import numpy as np
    from threadpoolctl import threadpool_limits

    sys.path.insert(0, str(HERE))
    from bench_forward import pyeit_protocol, skfem_pipeline

    threadpool_limits(1)
    el = {int(e[0]) for e in mesh.electrodes}
    ground = next(i for i in range(mesh.n_nodes) if i not in el)
    setup, assemble, factorise, solve = skfem_pipeline(
        mesh, np.ones(mesh.n_elements), pyeit_protocol(), ground
    )
    state = setup()
    return lambda: solve(factorise(assemble(state)))


def worker(name: str) -> None:
    import eittrack_rs as et

    fn, repeat = workload(name)
    print(json.dumps({"seconds": best_time(fn, repeat), "threads": et.get_num_threads()}))


def measure(name: str, value: str | None) -> tuple[float, int]:
    env = dict(os.environ)
    env.pop(ENV, None)
    if value is not None:
        env[ENV] = value
    out = subprocess.run(
        [sys.executable, __file__, "--worker", name],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    r = json.loads(out.stdout.strip().splitlines()[-1])
    return r["seconds"], r["threads"]


def busy_loop() -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", "while True: pass"])


def one_load(load: str, rounds: int, workloads) -> dict:
    spinner = busy_loop() if load == "loaded" else None
    try:
        time.sleep(0.5 if spinner else 0.0)
        best: dict = {}
        threads: dict = {}
        for _ in range(rounds):
            for name in workloads:
                runs = [(label, value) for label, value in SETTINGS]
                if name == "solve":
                    runs.append(("skfem", None))
                for label, value in runs:
                    t, n = measure("skfem" if label == "skfem" else name, value)
                    key = (name, label)
                    best[key] = min(best.get(key, float("inf")), t)
                    threads[key] = n
    finally:
        if spinner is not None:
            spinner.kill()
            spinner.wait()
    return {"best": best, "threads": threads}


def fmt(s: float) -> str:
    return f"{s * 1e3:.1f} ms" if s < 1.0 else f"{s:.2f} s"


def report(load: str, res: dict, workloads, loadavg: tuple) -> bool:
    best, threads = res["best"], res["threads"]
    print(f"\n{load}: load average before {loadavg[0]}, after {loadavg[1]}")
    head = f"default ({threads[(workloads[0], 'default')]} threads)"
    print(f"{'workload':<18} {head:>22} {'1 thread':>12} {'ratio':>7}")
    ok = True
    for name in workloads:
        d, one = best[(name, "default")], best[(name, "1 thread")]
        ok &= d <= 1.10 * one
        print(f"{name:<18} {fmt(d):>22} {fmt(one):>12} {d / one:7.2f}")
    if ("solve", "skfem") in best:
        s, d = best[("solve", "skfem")], best[("solve", "default")]
        ok &= s >= 3.0 * d
        print(f"scikit-fem + SuperLU (BLAS 1 thread) {fmt(s)}, ours {fmt(d)}: {s / d:.1f}x")
    return ok


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--load", choices=("idle", "loaded", "both"), default="both")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds; best of them")
    ap.add_argument("--workloads", nargs="+", default=list(WORKLOADS), choices=WORKLOADS)
    a = ap.parse_args(argv)
    if a.worker:
        worker(a.worker)
        return 0
    loads = ("idle", "loaded") if a.load == "both" else (a.load,)
    print(f"{os.cpu_count()} CPUs; {a.rounds} interleaved rounds; times: best of the rounds")
    ok = True
    for load in loads:
        before = " ".join(f"{x:.2f}" for x in os.getloadavg())
        res = one_load(load, a.rounds, a.workloads)
        after = " ".join(f"{x:.2f}" for x in os.getloadavg())
        ok &= report(load, res, a.workloads, (before, after))
    print("\nall within the rule" if ok else "\nSOME FIGURE BREAKS THE RULE")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
