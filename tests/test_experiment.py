"""The paper's experiment: simulation, outputs, repeatability and the command line."""

import csv
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from eittrack_rs import _core
from eittrack_rs import experiment as ex
from eittrack_rs.experiment import report

TINY = dict(reps=2, frames=40, snrs=(80.0, 20.0))


@pytest.fixture(scope="module")
def setup():
    return ex.build_setup(ex.Config(**TINY))


def test_random_walk_steps_to_an_adjacent_element_every_frame(setup):
    """Reference: the adjacency (shares an edge or a node) recomputed in numpy from the
    forward mesh's element-node incidence."""
    cfg = ex.Config(reps=5, frames=400)
    paths = ex.simulate_paths(setup, cfg, 3, cfg.reps)
    elems = setup.forward_mesh.elements
    shared = {
        (a, b)
        for a in range(len(elems))
        for b in range(len(elems))
        if a != b and set(elems[a]) & set(elems[b])
    }
    steps = {(int(a), int(b)) for p in paths for a, b in zip(p[:-1], p[1:])}
    assert all(a != b for a, b in steps)
    assert steps <= shared


def test_simulated_noise_has_the_requested_snr(setup):
    """Measured on the simulated noise itself: 20 log10(rms(v) / rms(noise)) over all frames
    equals the requested SNR within 0.1 dB (96,000 samples)."""
    cfg = ex.Config(reps=4, frames=125)
    paths = ex.simulate_paths(setup, cfg, 0, cfg.reps)
    v = setup.dictionary[paths]
    for k, snr in enumerate((100.0, 40.0, 20.0)):
        y = ex.simulate_frames(setup, paths, snr, ex.noise_seeds(0, cfg.reps, k))
        noise = y - (v - setup.v0)
        measured = 20 * np.log10(np.sqrt(np.mean(v**2)) / np.sqrt(np.mean(noise**2)))
        assert abs(measured - snr) < 0.1, (snr, measured)


def test_tiny_run_matches_a_numpy_jac_and_repeats_exactly():
    """Reference for the JAC rows: the same simulated frames tracked in plain numpy (H from
    ``np.linalg.solve`` of the regularised normal equations, argmax, distances), to 1e-12."""
    cfg = ex.Config(**TINY, methods=("jac", "kf", "hmm"))
    a = ex.run(cfg)
    b = ex.run(ex.Config(**TINY, methods=("jac", "kf", "hmm")))
    assert a.rows == b.rows
    setup = ex.build_setup(cfg)
    j = setup.jacobian
    jtj = j.T @ j
    h = np.linalg.solve(jtj + cfg.lam * np.diag(np.diag(jtj) ** 0.5), j.T)
    paths = ex.simulate_paths(setup, cfg, cfg.seed, cfg.reps)
    for k, snr in enumerate(cfg.snrs):
        y = ex.simulate_frames(setup, paths, snr, ex.noise_seeds(cfg.seed, cfg.reps, k))
        est = setup.inverse_mesh.centroids[np.argmax(y @ h.T, axis=-1)]
        ref = np.linalg.norm(est - setup.forward_mesh.centroids[paths], axis=-1).mean(axis=1)
        got = [r[4] for r in a.rows if r[1:4] == (snr, "jac", "paper")]
        np.testing.assert_allclose(got, ref, rtol=1e-12)
    c = ex.run(ex.Config(**TINY, methods=("jac",), seed=5))
    assert [r[4] for r in c.rows] != [r[4] for r in a.rows if r[2] == "jac"]


def test_outputs_are_written_and_well_formed(tmp_path):
    cfg = ex.Config(**TINY, methods=("jac", "kf", "hmm"), tune=True, tune_reps=2)
    res = ex.run(cfg)
    paths = report.write_all(res, str(tmp_path))
    names = sorted(os.path.basename(p) for p in paths)
    assert names == sorted(
        [
            "results.csv",
            "summary.md",
            "config.json",
            "boxplots.png",
            "mae_vs_snr.png",
            "trajectory.png",
        ]
    )
    with open(tmp_path / "results.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 * 2 * 3 * 2  # reps x snrs x methods x (paper, tuned)
    assert {r["params"] for r in rows} == {"paper", "tuned"}
    assert all(0 <= float(r["mae"]) <= 2 for r in rows)
    summary = (tmp_path / "summary.md").read_text()
    assert "| 80 |" in summary and "hmm < jac" in summary and "floor" in summary
    conf = json.loads((tmp_path / "config.json").read_text())
    assert conf["config"]["reps"] == 2 and "eittrack_rs" in conf
    for png in ("boxplots.png", "mae_vs_snr.png", "trajectory.png"):
        assert (tmp_path / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "eittrack_rs", *args], capture_output=True, text=True, timeout=300
    )


@pytest.mark.parametrize(
    "args",
    [["--snr", "abc"], ["--reps", "0"], ["--methods", "nope"], ["--out", "/proc/no-such/dir"]],
)
def test_bad_arguments_give_one_line_and_nonzero_exit(args):
    r = _cli("experiment", *args)
    assert r.returncode != 0
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr


def test_cli_quick_run_is_repeatable(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    for out in (a, b):
        r = _cli(
            "experiment",
            "--reps",
            "1",
            "--frames",
            "30",
            "--snr",
            "60",
            "--seed",
            "7",
            "--no-progress",
            "--out",
            str(out),
        )
        assert r.returncode == 0, r.stderr
    assert (a / "results.csv").read_text() == (b / "results.csv").read_text()
    assert _cli("--version").stdout.startswith("eittrack-rs ")


def test_fused_pass_equals_the_separate_functions(setup):
    """``locate_paper`` (one pass that simulates and tracks frame by frame, never storing a
    frame) against ``locate`` on stored frames (``noisy_frames``; H y and its argmax; the
    Kalman filter's ``filter_argmax``; ``paper_log_emission`` then ``viterbi_batch``): the
    same estimates exactly (the same noise streams and arithmetic), with JAC and HMM
    sharing one H, with different lambdas, and for each method alone. 11 repetitions: one
    full group of 8 Viterbi lanes and one partial."""
    cfg = ex.Config(reps=11, frames=60)
    paths = ex.simulate_paths(setup, cfg, 5, cfg.reps)
    base = ex.default_params(cfg)
    cases = (
        {"jac": base, "kf": base, "hmm": base},
        {"jac": dict(base, lam=1e-4), "hmm": base, "kf": dict(base, q=1e-3)},
        {"hmm": dict(base, floor=1e-6)},
        {"kf": base},
        {"jac": base},
    )
    for k, snr in enumerate((100.0, 20.0)):
        seeds = ex.noise_seeds(5, cfg.reps, k)
        frames = ex.Frames(ex.simulate_frames(setup, paths, snr, seeds), setup)
        for todo in cases:
            centers, secs = ex.locate_paper(todo, setup, paths, snr, seeds)
            assert set(centers) == set(todo)
            assert set(secs) == {"noise", "jac", "kf", "hmm"}
            for m, p in todo.items():
                np.testing.assert_array_equal(centers[m], ex.locate(m, frames, setup, p))


def test_fused_pass_refuses_bad_input_by_name(setup):
    paths = np.zeros((2, 5), dtype=np.int64)
    seeds = np.arange(2, dtype=np.uint64)
    h = setup.h(1e-2)
    bad_h = h.copy()
    bad_h[3, 4] = np.nan
    hmm = dict(transition=setup.transition, log_pi=setup.log_pi)
    bad_kf = _core.KalmanFilter(setup.a_matrix, setup.jacobian[:-1], 1.0, 1.0, 10)
    cases = [
        (dict(h_jac=h, sign=0.5), "sign"),
        (dict(h_jac=h[:, :-1]), "h_jac"),
        (dict(h_jac=bad_h), "h_jac"),
        (dict(h_hmm=h), "h_hmm"),
        (dict(h_hmm=h[:-1], **hmm), "h_hmm"),
        (dict(h_hmm=h, **hmm, floor=0.0), "floor"),
        (dict(h_hmm=h, transition=setup.transition, log_pi=setup.log_pi * np.nan), "log_pi"),
        (dict(h_jac=h, paths=paths - 1), "paths"),
        (dict(h_jac=h, paths=paths + 10**6), "paths"),
        (dict(h_jac=h, seeds=seeds[:1]), "paths"),
        (dict(h_jac=h, snr=np.nan), "snr"),
        (dict(kalman=bad_kf), "kalman"),
    ]
    for kw, name in cases:
        args = (kw.pop("paths", paths), kw.pop("snr", 20.0), kw.pop("seeds", seeds))
        with pytest.raises(ValueError, match=name):
            _core.track_simulated(setup.dictionary, setup.v0, *args, **kw)


def test_a_non_empty_out_is_refused_and_force_replaces_it_whole(tmp_path):
    """Reference: the directory's own listing and bytes before and after. A second run into a
    non-empty --out exits non-zero with one line and leaves it as it was; --force replaces
    it whole (the old file is gone, the new outputs are there, nothing staged is left)."""
    out = tmp_path / "out"
    out.mkdir()
    (out / "mine.txt").write_text("keep me")
    args = ("experiment", "--reps", "1", "--frames", "20", "--snr", "60", "--no-progress")
    r = _cli(*args, "--out", str(out))
    assert r.returncode != 0 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "--force" in r.stderr
    assert sorted(p.name for p in out.iterdir()) == ["mine.txt"]
    assert (out / "mine.txt").read_text() == "keep me"
    r = _cli(*args, "--out", str(out), "--force")
    assert r.returncode == 0, r.stderr
    names = sorted(p.name for p in out.iterdir())
    assert "mine.txt" not in names and "results.csv" in names
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_staged_output_leaves_nothing_when_the_command_fails(tmp_path):
    """A failure half-way through writing: the earlier run's directory is untouched and the
    staging directory is removed (``cli/output.py``)."""
    from eittrack_rs.cli.output import staged_output

    out = tmp_path / "out"
    out.mkdir()
    (out / "results.csv").write_text("old")
    with pytest.raises(RuntimeError, match="half-way"):
        with staged_output(str(out), force=True) as stage:
            with open(os.path.join(stage, "results.csv"), "w") as f:
                f.write("new")
            raise RuntimeError("half-way")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    assert (out / "results.csv").read_text() == "old"
