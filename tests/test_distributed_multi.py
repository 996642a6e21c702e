"""The multi-target scenario as tasks (``experiment.multi.run_multi``): in-process or on a Dask
cluster of 1, 2 or 3 workers, any chunking, with a killed worker or an interruption and
``--resume``, results.csv is the same byte for byte.

The reference is the in-process run with one task per cell (all repetitions at once, as the
scenario ran before it was split into tasks). BLAS runs one thread in this module, as on the
workers (Dask's nanny sets OPENBLAS_NUM_THREADS=1): a second OpenBLAS thread makes
track_multi's small products about 10x slower on a loaded 2-core machine. That the rows do not
depend on it is checked once, on one cell.
"""

from __future__ import annotations

import os
import tempfile

import pytest
from checks import killing_a_busy_worker
from threadpoolctl import threadpool_limits

from eittrack_rs.cli import main
from eittrack_rs.experiment import Config
from eittrack_rs.experiment.distributed import connect
from eittrack_rs.experiment.multi import run_cell, run_multi, worker_multi_setup
from eittrack_rs.experiment.multi_report import write_csv
from eittrack_rs.experiment.tasks import Store, chunks

pytest.importorskip("dask.distributed")

#: 3 repetitions x 30 frames at 2 SNRs, on a coarse state mesh (473 states, not 862).
TINY = dict(reps=3, frames=30, snrs=(60.0, 20.0), state_h0=0.12)
#: 2 SNRs x (3 methods + 5 separations of the two-target runs).
CELLS = 2 * (3 + 5)
#: A jac-peaks tuning task per SNR and the trajectory sample.
OTHER_TASKS = 2 + 1


@pytest.fixture(scope="module", autouse=True)
def one_blas_thread():
    with threadpool_limits(1):
        yield


def csv_of(res) -> bytes:
    with tempfile.TemporaryDirectory() as d:
        with open(write_csv(res, os.path.join(d, "results.csv")), "rb") as f:
            return f.read()


@pytest.fixture(scope="module")
def reference() -> bytes:
    cfg = Config(**TINY)
    res = run_multi(cfg, chunk_size=cfg.reps)
    assert res.tasks.tasks == OTHER_TASKS + CELLS
    return csv_of(res)


def test_a_cell_does_not_depend_on_the_blas_threads():
    setup = worker_multi_setup(Config(**TINY))
    rows = {}
    for n in (1, 2):
        with threadpool_limits(n):
            rows[n] = [r[:5] for r in run_cell(setup, 0, "track-multi", range(2))]
    assert rows[1] == rows[2]


def test_results_csv_holds_no_seconds(reference):
    header = reference.split(b"\r\n")[0].decode()
    assert header.startswith("rep,snr,method,separation,gospa,") and "seconds" not in header
    # 3 repetitions per cell, a header.
    assert reference.count(b"\r\n") == 1 + CELLS * 3


def test_in_process_csv_does_not_depend_on_the_chunk_size(reference):
    res = run_multi(Config(**TINY), chunk_size=1)
    assert csv_of(res) == reference
    assert res.tasks.tasks == OTHER_TASKS + CELLS * 3


def test_two_workers_give_the_in_process_csv(client, reference):
    res = run_multi(Config(**TINY), client, chunk_size=2)
    assert csv_of(res) == reference
    assert res.tasks.workers == 2
    assert res.tasks.tasks == OTHER_TASKS + CELLS * len(chunks(3, 2))


@pytest.mark.parametrize(("workers", "size"), [(1, 2), (3, 1)])
def test_one_and_three_workers_give_the_in_process_csv(reference, workers, size):
    with connect(workers=workers) as c:
        res = run_multi(Config(**TINY), c, chunk_size=size)
    assert csv_of(res) == reference
    assert res.tasks.workers == workers


def test_a_worker_killed_mid_run_costs_a_retry_not_the_run(client, reference, tmp_path):
    """SIGKILL to a worker running a task once the run is under way: the scheduler reruns its
    task on the other worker (and the nanny restarts it)."""
    cfg = Config(**TINY)
    store = Store(str(tmp_path / "cells"), cfg, "multi")
    with killing_a_busy_worker(client, lambda: store.saved >= 4) as killed:
        res = run_multi(cfg, client, chunk_size=1, store=store)
    assert killed, "no worker was killed: the run ended first"
    assert csv_of(res) == reference
    client.wait_for_workers(2, timeout=60)
    assert killed[0] not in client.run(os.getpid).values()


def _cli(out, *extra):
    """The command on 2 repetitions x 30 frames at 2 SNRs (its default state mesh)."""
    return main(
        ["experiment", "--scenario", "multi", "--reps", "2", "--frames", "30", "--snr", "60,20"]
        + ["--no-progress", "--out", str(out), *extra]
    )


@pytest.fixture(scope="module")
def clean(tmp_path_factory) -> bytes:
    """The command's in-process results.csv, with its default chunking (a task per cell)."""
    out = tmp_path_factory.mktemp("multi") / "clean"
    assert _cli(out) == 0
    return (out / "results.csv").read_bytes()


def test_an_interrupted_run_resumes_recomputing_only_the_missing_tasks(
    clean, tmp_path, monkeypatch, capsys
):
    """In-process the tasks run in order: the 2 tuning tasks, the sample, the 28 tasks of the
    7 cells per SNR that need no tuning, then the 4 of jac-peaks. Interrupted (a
    KeyboardInterrupt) after the first jac-peaks task is saved, the command keeps the 32
    finished tasks beside --out and writes nothing to --out; with --resume it computes only the
    other 3, with the tuned parameters it loaded, and writes the uninterrupted results.csv."""
    save, saved, interrupt = Store.save, [], True

    def recording(self, task, result):
        save(self, task, result)
        saved.append(task.key)
        if len(saved) == 32 and interrupt:
            raise KeyboardInterrupt

    monkeypatch.setattr(Store, "save", recording)
    out, partial = tmp_path / "out", tmp_path / "out.partial"
    assert _cli(out, "--chunk-size", "1") == 130
    assert not out.exists()
    assert saved[-1].startswith("multi-snr0-jac-peaks-")
    assert sorted(os.listdir(partial / "cells")) == sorted(k + ".pkl" for k in saved)
    first = set(saved)
    saved.clear()
    interrupt = False
    assert _cli(out, "--chunk-size", "1", "--resume") == 0
    # 2 tuning tasks, the sample, 2 SNRs x 8 cells x 2 one-repetition chunks.
    assert "resumed 32 of 35 tasks" in capsys.readouterr().out
    assert len(saved) == 3 and not first & set(saved)
    assert (out / "results.csv").read_bytes() == clean
    assert not partial.exists()


def test_the_command_on_a_scheduler_writes_the_in_process_results_csv(client, clean, tmp_path):
    """--scheduler (and so --workers, the same client) and --chunk-size for --scenario multi."""
    address = client.scheduler_info()["address"]
    out = tmp_path / "dask"
    assert _cli(out, "--scheduler", address, "--chunk-size", "1") == 0
    assert (out / "results.csv").read_bytes() == clean


def test_resume_refuses_the_tasks_of_the_other_scenario(tmp_path):
    Store(str(tmp_path / "p"), Config())
    with pytest.raises(ValueError, match="differs in scenario"):
        Store(str(tmp_path / "p"), Config(), "multi")


@pytest.mark.parametrize(
    "extra, named",
    [(["--methods", "jac"], "--methods"), (["--tune"], "--tune"), (["--lam", "0.1"], "--lam")],
)
def test_single_target_options_are_refused_for_the_multi_scenario(tmp_path, capsys, extra, named):
    """The multi scenario runs track_multi and its baselines; an option it would ignore is a
    one-line error naming it, before any work, and nothing is written."""
    out = tmp_path / "run"
    assert _cli(out, *extra) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and named in err[0] and "single-target" in err[0], err
    assert not out.exists()
