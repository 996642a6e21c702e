"""The experiment as tasks: in-process or on a Dask cluster, any chunking, with a killed worker
or an interruption and ``--resume``, the rows are the same bit for bit.

The reference for every comparison is the whole run done as one batch (all repetitions of a
SNR at once, as the experiment ran before it was split into tasks), so equality is exact
(``==`` on floats, byte equality of ``results.csv``): any dependence on the chunking, the
worker or the order of completion would show as a difference in the last bit.
"""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
from checks import killing_a_busy_worker

from eittrack_rs import experiment as ex
from eittrack_rs.cli import main
from eittrack_rs.experiment.tasks import Store, chunks

dd = pytest.importorskip("dask.distributed")

ALL = ("jac", "kf", "hmm", "hmm-likelihood", "hmm-likelihood-viterbi")
SMALL = dict(reps=5, frames=20, snrs=(80.0, 20.0), methods=ALL)


@pytest.fixture(scope="module")
def reference():
    """The SMALL run in-process with one task per cell (chunks of all repetitions)."""
    cfg = ex.Config(**SMALL)
    return ex.run(cfg, chunk_size=cfg.reps)


def test_a_range_of_repetitions_draws_the_rows_of_the_whole_run():
    """Reference: the whole run's paths and noise seeds, sliced."""
    cfg = ex.Config(reps=7, frames=25)
    setup = ex.build_setup(cfg)
    paths = ex.simulate_paths(setup, cfg, 3, cfg.reps)
    seeds = ex.noise_seeds(3, cfg.reps, 1)
    for r0, r1 in chunks(cfg.reps, 3):
        np.testing.assert_array_equal(ex.simulate_paths(setup, cfg, 3, r1 - r0, r0), paths[r0:r1])
        np.testing.assert_array_equal(ex.noise_seeds(3, r1 - r0, 1, r0), seeds[r0:r1])
    assert chunks(7, 3) == [(0, 3), (3, 6), (6, 7)]


def test_one_task_per_cell_is_the_one_batch_computation(reference):
    """Reference: every method on the whole SNR's frames at once, by the experiment's own
    building blocks without the task layer (``locate_paper`` fused, ``locate`` on frames)."""
    cfg = reference.config
    setup = ex.build_setup(cfg)
    paths = ex.simulate_paths(setup, cfg, cfg.seed, cfg.reps)
    for k, s in enumerate(cfg.snrs):
        seeds = ex.noise_seeds(cfg.seed, cfg.reps, k)
        todo = {m: ex.method_params(m, cfg, setup, s) for m in ex.PAPER_METHODS}
        centers, _ = ex.locate_paper(todo, setup, paths, s, seeds)
        frames = ex.Frames(ex.simulate_frames(setup, paths, s, seeds), setup)
        for m in ex.LIKELIHOOD_METHODS:
            centers[m] = ex.locate(m, frames, setup, ex.method_params(m, cfg, setup, s))
        for m in ALL:
            want = ex.mean_errors(paths, centers[m], setup).tolist()
            assert reference.mae(m, s, "paper").tolist() == want, (m, s)


@pytest.mark.parametrize("size", [1, 2])
def test_in_process_rows_do_not_depend_on_the_chunk_size(reference, size):
    res = ex.run(ex.Config(**SMALL), chunk_size=size)
    assert res.rows == reference.rows
    # 2 SNRs x (the fused paper group + 2 likelihood methods) x the chunks of 5 repetitions.
    assert res.tasks.tasks == 2 * 3 * len(chunks(5, size))


def test_two_workers_give_the_in_process_rows(client, reference):
    """Chunks of 2 here, of 1 in the killed-worker test below."""
    res = ex.run(ex.Config(**SMALL), client, chunk_size=2)
    assert res.rows == reference.rows
    assert res.tasks.workers == 2


def test_tuning_on_the_cluster_picks_the_in_process_parameters(client):
    """The tuning grid's cells are tasks too: the same chosen parameters and rows."""
    cfg = ex.Config(reps=2, frames=20, snrs=(60.0,), methods=("jac", "kf"), tune=True, tune_reps=3)
    here = ex.run(cfg, chunk_size=cfg.reps)
    there = ex.run(cfg, client, chunk_size=2)
    assert there.params == here.params
    assert there.rows == here.rows


def test_a_worker_killed_mid_run_costs_a_retry_not_the_run(client, reference, tmp_path):
    """SIGKILL to the process of a worker that is running a task, once the run is under
    way: the scheduler reschedules its tasks on the other worker (and the nanny restarts it)."""
    cfg = ex.Config(**SMALL)
    store = Store(str(tmp_path / "cells"), cfg)
    with killing_a_busy_worker(client, lambda: store.saved >= 2) as killed:
        res = ex.run(cfg, client, chunk_size=1, store=store)
    assert killed, "no worker was killed: the run ended first"
    assert res.rows == reference.rows
    client.wait_for_workers(2, timeout=60)
    assert killed[0] not in client.run(os.getpid).values()


def _cli(out, *extra):
    return main(
        ["experiment", "--reps", "4", "--frames", "20", "--snr", "80,20", "--no-progress"]
        + ["--methods", "jac,kf,hmm-likelihood", "--out", str(out), *extra]
    )


def test_an_interrupted_run_resumes_recomputing_only_the_missing_tasks(
    tmp_path, monkeypatch, capsys
):
    """Interrupted (a KeyboardInterrupt right after the 3rd task is saved), the command keeps
    the finished tasks beside --out and writes nothing to --out; without --resume it refuses
    to discard them; with --resume it computes only the other tasks and writes the
    results.csv of an uninterrupted run, byte for byte."""
    assert _cli(tmp_path / "clean", "--chunk-size", "1") == 0
    save = Store.save

    def interrupting(self, task, result):
        save(self, task, result)
        if self.saved == 3:
            raise KeyboardInterrupt

    monkeypatch.setattr(Store, "save", interrupting)
    out = tmp_path / "out"
    assert _cli(out, "--chunk-size", "1") == 130
    monkeypatch.setattr(Store, "save", save)
    assert not out.exists()
    partial = tmp_path / "out.partial"
    assert len(os.listdir(partial / "cells")) == 3
    assert _cli(out, "--chunk-size", "1") == 1
    assert "--resume" in capsys.readouterr().err
    assert _cli(out, "--chunk-size", "1", "--resume") == 0
    # 2 SNRs x (the fused paper group + hmm-likelihood) x 4 one-repetition chunks.
    assert "resumed 3 of 16 tasks" in capsys.readouterr().out
    assert (out / "results.csv").read_bytes() == (tmp_path / "clean" / "results.csv").read_bytes()
    assert not partial.exists()


def test_resume_refuses_the_tasks_of_another_configuration(tmp_path):
    Store(str(tmp_path / "p"), ex.Config(reps=4))
    with pytest.raises(ValueError, match="differs in reps"):
        Store(str(tmp_path / "p"), ex.Config(reps=5))


def _shell(*args, timeout=300):
    cmd = [sys.executable, "-m", "eittrack_rs", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


def test_workers_2_from_the_shell_writes_the_in_process_results_csv(tmp_path):
    """The command's own cluster (the likelihood methods on a cluster: the tests above)."""
    common = ["experiment", "--reps", "3", "--frames", "20", "--snr", "80,20", "--no-progress"]
    common += ["--methods", "jac,kf,hmm"]
    a = _shell(*common, "--out", str(tmp_path / "a"))
    b = _shell(*common, "--workers", "2", "--chunk-size", "2", "--out", str(tmp_path / "b"))
    assert a.returncode == 0 and b.returncode == 0, (a.stderr, b.stderr)
    assert (tmp_path / "a" / "results.csv").read_bytes() == (
        tmp_path / "b" / "results.csv"
    ).read_bytes()


def test_a_script_that_imports_the_package_first_still_gets_one_thread_per_worker(tmp_path):
    """A spawned worker re-imports the script that started the cluster: with eittrack-rs
    imported at its top, the worker reads its thread setting before the nanny's environment
    variables exist. connect() pins every worker's pool anyway (experiment/dask_plugin.py);
    without that the workers here report the machine's core count (2 and more) and share
    the cores four threads to two."""
    script = tmp_path / "driver.py"
    script.write_text(
        "import eittrack_rs as et\n"
        "from eittrack_rs.experiment.distributed import connect\n"
        "if __name__ == '__main__':\n"
        "    with connect(workers=1) as client:\n"
        "        print(sorted(client.run(et.get_num_threads).values()))\n"
    )
    p = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, timeout=300, cwd=tmp_path
    )
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip().splitlines()[-1] == "[1]"


def test_the_local_workers_keep_glibc_s_adaptive_malloc(client):
    """Dask's nanny sets MALLOC_TRIM_THRESHOLD_=65536 in every worker it spawns, which
    freezes glibc's mmap threshold: each temporary array over 128 KiB is then mapped and
    unmapped anew (``track_multi`` 1.39 s -> 1.93 s per sequence, measured). The local
    cluster of ``connect`` leaves it out of the workers' environment, and keeps the rest of
    the nanny's (one BLAS thread)."""
    env = client.run(
        lambda: {k: os.environ.get(k) for k in ("MALLOC_TRIM_THRESHOLD_", "OPENBLAS_NUM_THREADS")}
    )
    assert len(env) == 2
    for e in env.values():
        assert e == {"MALLOC_TRIM_THRESHOLD_": None, "OPENBLAS_NUM_THREADS": "1"}


def test_an_unreachable_scheduler_is_one_line_and_an_error_not_a_hang(tmp_path):
    """The timeout only guards against a hang; the connection gives up after 5 s."""
    p = _shell(
        "experiment",
        "--quick",
        "--scheduler",
        "tcp://127.0.0.1:9",
        "--out",
        str(tmp_path / "x"),
        timeout=120,
    )
    assert p.returncode == 1
    assert p.stderr.count("\n") == 1 and "cannot reach 'tcp://127.0.0.1:9'" in p.stderr
    assert not (tmp_path / "x").exists()


def test_the_package_and_an_in_process_run_need_no_dask():
    """With dask made unimportable: the in-process run works, and asking for workers says
    which extra to install."""
    code = (
        "import sys; sys.modules['dask'] = None; sys.modules['distributed'] = None\n"
        "from eittrack_rs import experiment as ex\n"
        "from eittrack_rs.experiment.distributed import connect\n"
        "ex.run(ex.Config(reps=2, frames=10, snrs=(20.0,)))\n"
        "try:\n"
        "    with connect(workers=2): pass\n"
        "except ImportError as e: print(e)\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert "eittrack-rs[dask]" in p.stdout
