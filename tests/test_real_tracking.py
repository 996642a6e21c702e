"""Tracking the rotating rod of the IIRC 2006 tank data (EIDORS sample data), end to end.

Package only: ``et.disk_mesh`` / ``et.Protocol.adjacent`` / ``et.ForwardModel`` as the model,
``et.from_eidors_layout`` and ``et.calibrate`` to read the file, ``et.track_jac`` and
``et.track_hmm`` and ``et.track`` to track, and the ``eittrack track`` command in a
subprocess.

The data (``iirc_data_2006.mat``: ``v_reference`` 256 x 1, ``v_rotate`` 256 x 100, complex)
are looked for in ``../shared/data/eidors/`` next to the repository, else under
``$EITTRACK_SHARED/data/eidors/`` (``EITTRACK_SHARED`` = a copy of the ``shared`` directory).
Tests that need them skip, saying so, when neither exists; the error-path tests that only need
a synthetic file always run.

What the tank did: a 2 cm plexiglas rod turned about 2.8 times at a constant distance from
the centre. Criteria (issue 6), for both trackers: the unwrapped angle of the estimate steps
backwards (against the net direction) by more than 0.01 rad in at most 2% of the steps,
|turns| is in [2.6, 3.0], and the radius has a standard deviation of at most 0.06 tank radii.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import eittrack_rs as et

L = 16
N_MEAS = 208
N_FRAMES = 100
IIRC_REL = Path("data") / "eidors" / "iirc_data_2006.mat"
ENV = "EITTRACK_SHARED"


def iirc_path() -> Path | None:
    """``../shared/data/eidors/iirc_data_2006.mat``, else under ``$EITTRACK_SHARED``; or None."""
    candidates = [Path(__file__).resolve().parents[2] / "shared" / IIRC_REL]
    if os.environ.get(ENV):
        candidates.append(Path(os.environ[ENV]) / IIRC_REL)
    return next((p for p in candidates if p.is_file()), None)


IIRC = iirc_path()
ABSENT = (
    f"IIRC rod data absent: neither ../shared/{IIRC_REL.as_posix()} (next to the repository) "
    f"nor ${ENV}/{IIRC_REL.as_posix()} exists"
)


def motion(centers: np.ndarray) -> dict:
    """Angle, radius and the three criteria of a (T, 2) trajectory."""
    angle = np.unwrap(np.arctan2(centers[:, 1], centers[:, 0]))
    radius = np.hypot(centers[:, 0], centers[:, 1])
    net = angle[-1] - angle[0]
    steps = np.sign(net) * np.diff(angle)  # positive = along the net rotation
    return {
        "turns": net / (2 * np.pi),
        "monotone": float(np.mean(steps >= -0.01)),
        "radius_mean": float(radius.mean()),
        "radius_std": float(radius.std()),
    }


@pytest.fixture(scope="module")
def iirc():
    if IIRC is None:
        pytest.skip(ABSENT)
    sio = pytest.importorskip("scipy.io")
    return sio.loadmat(IIRC)


@pytest.fixture(scope="module")
def model():
    mesh = et.disk_mesh(L, h0=0.1)
    protocol = et.Protocol.adjacent(L)
    return mesh, protocol, et.ForwardModel(mesh, protocol)


@pytest.fixture(scope="module")
def y(iirc, model):
    _, protocol, fwd = model
    frames = et.from_eidors_layout(iirc["v_rotate"])
    ref = et.from_eidors_layout(iirc["v_reference"])
    assert frames.shape == (N_FRAMES, N_MEAS)
    assert ref.shape == (1, N_MEAS)
    assert protocol.n_meas == N_MEAS
    out = et.calibrate(frames, ref[0], fwd)
    assert out.shape == (N_FRAMES, N_MEAS)
    assert np.isfinite(out).all()
    return out


@pytest.fixture(scope="module")
def tracks(y, model):
    mesh, protocol, _ = model
    return {
        "jac": et.track_jac(y, mesh, protocol=protocol, contrast="insulating"),
        "hmm": et.track_hmm(y, mesh, protocol=et.Protocol.adjacent(L), contrast="insulating"),
    }


# --------------------------------------------------------------------------- the library


@pytest.mark.parametrize("method", ["jac", "hmm"])
def test_rod_turns_steadily_at_constant_radius(tracks, method):
    res = tracks[method]
    assert res.path.shape == (N_FRAMES,)
    assert res.centers.shape == (N_FRAMES, 2)
    m = motion(res.centers)
    assert m["monotone"] >= 0.98, m
    assert 2.6 <= abs(m["turns"]) <= 3.0, m
    assert m["radius_std"] <= 0.06, m
    assert 0.3 <= m["radius_mean"] <= 0.6, m  # the rod is neither at the centre nor the wall


def test_jac_and_hmm_agree(tracks):
    mj, mh = motion(tracks["jac"].centers), motion(tracks["hmm"].centers)
    assert np.sign(mj["turns"]) == np.sign(mh["turns"])
    dist = np.hypot(*(tracks["jac"].centers - tracks["hmm"].centers).T)
    assert np.median(dist) <= 0.1, np.median(dist)


def test_wrong_sign_breaks_the_criteria(y, model):
    """Negated difference data (a sign error, or --contrast conductive) fail the check."""
    mesh, protocol, _ = model
    for track in (et.track_jac, et.track_hmm):
        m = motion(track(-y, mesh, protocol=protocol, contrast="insulating").centers)
        assert m["monotone"] < 0.9, (track.__name__, m)


def circle_fit_rms(centers: np.ndarray) -> float:
    """The rms radial distance of a (T, 2) track from its least-squares circle (Kasa's
    algebraic fit: x^2 + y^2 = 2 a x + 2 b y + c, linear in a, b, c)."""
    a = np.column_stack([2 * centers, np.ones(len(centers))])
    (cx, cy, c), *_ = np.linalg.lstsq(a, (centers**2).sum(axis=1), rcond=None)
    r = np.hypot(centers[:, 0] - cx, centers[:, 1] - cy)
    return float(np.sqrt(np.mean((r - np.sqrt(c + cx**2 + cy**2)) ** 2)))


@pytest.mark.parametrize(
    ("electrode_width", "errors", "bound"),
    [(0.1, "absolute", 0.045), (0.1, "relative", 0.042), (None, "relative", 0.039)],
)
def test_et_track_on_the_tank_with_its_real_electrodes(iirc, electrode_width, errors, bound):
    """The tank's electrodes as they are (1 cm on a 20 cm tank: complete-electrode-model
    electrodes 0.1 rad wide; None: point electrodes, the CLI's model), the same model for the
    calibration (the reference frame in the model's units) and for et.track's state
    dictionary. Criteria of issue 11: monotone in at least 98% of steps, 2.6 to 3.0 turns.
    Best-fit-circle rms measured (docs/real-data.md, "What limits the circle": an ellipse of
    about 0.03 that JAC shares and the reference frame rules out as the tank's or the
    electrodes' shape, and a frame-to-frame jitter of about 0.02 in the data): 0.040 with
    absolute errors (bound 0.045, the paper HMM's 0.045-0.047 on these data), 0.039 with
    errors relative to |v0| (bound 0.042) and 0.036 on point electrodes (bound 0.039); the
    margins, about 0.003, are the spread of the variants measured there (0.038-0.040).
    JAC: 0.036 and 0.035 on the two models."""
    mesh = et.disk_mesh(L, h0=0.1, electrode_width=electrode_width)
    protocol = et.Protocol.adjacent(L)
    fwd = et.ForwardModel(mesh, protocol)
    y = et.calibrate(
        et.from_eidors_layout(iirc["v_rotate"]), et.from_eidors_layout(iirc["v_reference"])[0], fwd
    )
    res = et.track(y, mesh, protocol=protocol, contrast="insulating", errors=errors)
    m = motion(res.centers)
    assert m["monotone"] >= 0.98, m
    assert 2.6 <= abs(m["turns"]) <= 3.0, m
    assert circle_fit_rms(res.centers) <= bound
    assert res.spread.shape == (N_FRAMES,) and np.isfinite(res.spread).all()
    assert res.info["state_mesh_elements"] > mesh.n_elements


# --------------------------------------------------------------------------- the CLI


def eittrack(*args, cwd=None) -> subprocess.CompletedProcess:
    env = dict(os.environ, MPLBACKEND="Agg")
    return subprocess.run(
        [sys.executable, "-m", "eittrack_rs", "track", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=cwd,
        env=env,
    )


def assert_one_line_error(proc: subprocess.CompletedProcess) -> str:
    assert proc.returncode != 0, proc
    assert "Traceback" not in proc.stderr, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("eittrack track: error: "), lines[0]
    return lines[0]


def test_cli_tracks_the_rod(tmp_path, tracks):
    out = tmp_path / "out"
    proc = eittrack(
        IIRC,
        "--frames", "v_rotate",
        "--reference", "v_reference",
        "--layout", "eidors-adjacent-16",
        "--contrast", "insulating",
        "--method", "hmm",
        "--out", out,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    assert "100 frames tracked with hmm" in proc.stdout
    assert "turns" in proc.stdout

    lines = (out / "positions.csv").read_text().strip().splitlines()
    assert lines[0] == "frame,x,y,radius,angle_rad,element,spread"
    assert len(lines) == 1 + N_FRAMES
    rows = np.array([[float(v) for v in line.split(",")] for line in lines[1:]])
    assert rows.shape == (N_FRAMES, 7)
    assert np.isfinite(rows[:, :6]).all()
    assert np.isnan(rows[:, 6]).all()  # the paper HMM's Viterbi path has no spread
    np.testing.assert_array_equal(rows[:, 0], np.arange(N_FRAMES))
    np.testing.assert_allclose(rows[:, 3], np.hypot(rows[:, 1], rows[:, 2]), atol=2e-6)
    assert np.all(rows[:, 5] == np.round(rows[:, 5])) and rows[:, 5].min() >= 0
    # the same positions as the library's HMM on the same data
    np.testing.assert_array_equal(rows[:, 5].astype(np.int64), tracks["hmm"].path)
    np.testing.assert_allclose(rows[:, 1:3], tracks["hmm"].centers, atol=1e-6)
    m = motion(rows[:, 1:3])
    assert m["monotone"] >= 0.98 and 2.6 <= abs(m["turns"]) <= 3.0, m

    png = (out / "trajectory.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    assert png[12:16] == b"IHDR"
    assert int.from_bytes(png[16:20], "big") > 0 and int.from_bytes(png[20:24], "big") > 0


def test_cli_missing_variable_names_the_available_ones(tmp_path):
    if IIRC is None:
        pytest.skip(ABSENT)
    proc = eittrack(
        IIRC, "--frames", "v_rotat", "--reference", "v_reference", "--out", tmp_path / "o"
    )
    line = assert_one_line_error(proc)
    assert "'v_rotat'" in line
    for name in ("v_reference", "v_rotate"):
        assert name in line, line
    assert not (tmp_path / "o" / "positions.csv").exists()


def test_cli_wrong_layout_size(tmp_path):
    """No shared data needed: a synthetic file whose frames have no 256-slot axis."""
    sio = pytest.importorskip("scipy.io")
    path = tmp_path / "bad_layout.mat"
    sio.savemat(path, {"frames": np.ones((100, 7)), "ref": np.ones((L * L, 1))})
    proc = eittrack(path, "--frames", "frames", "--reference", "ref", "--out", tmp_path / "o")
    line = assert_one_line_error(proc)
    assert "'frames'" in line and "(100, 7)" in line and "256" in line, line


def test_cli_reference_with_a_zero(tmp_path, iirc):
    sio = pytest.importorskip("scipy.io")
    ref = iirc["v_reference"].copy()
    ref[19, 0] = 0.0  # slot 19: stimulation 1, measurement 3, a kept channel (protocol row 13)
    path = tmp_path / "zero_reference.mat"
    sio.savemat(path, {"v_rotate": iirc["v_rotate"], "v_reference": ref})
    proc = eittrack(
        path, "--frames", "v_rotate", "--reference", "v_reference", "--out", tmp_path / "o"
    )
    line = assert_one_line_error(proc)
    assert "'v_reference'" in line and "zero" in line and "channel 13" in line, line
