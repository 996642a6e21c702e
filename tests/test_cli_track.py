"""``eittrack track``: the file formats, the malformed-input errors, ``--online`` and
``--animate``.

The data are IIRC-like but synthetic, so that every test runs without the shared files: a
target turning on a circle of radius 0.45 (one model element per frame, the element nearest
the circle point), its absolute frames ``g * v(sigma_t)`` from the forward model's dictionary
with a per-channel gain ``g`` of random sign and scale (what the calibration must undo), in
the 256-slot EIDORS layout with junk in the 48 unused slots (what the layout mapping must
drop). The command runs on the same model mesh (``--h0 0.2``), so the calibrated data are
exactly the model's difference frames ``v(sigma_t) - v0`` and the references below are
computed from those directly, without the files, the layout or the calibration.

Tests of ``--method track`` and ``--max-targets`` need ``et.track`` (``track/auto.py``) and
``et.track_multi`` (``track/multi.py``): they skip, saying so, until those are merged.
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys

import numpy as np
import pytest

import eittrack_rs as et
from eittrack_rs.cli import main
from eittrack_rs.io import eidors_adjacent_slots
from eittrack_rs.model.reconstruction import DEFAULT_LAM
from eittrack_rs.plots import animation_frames

L = 16
H0 = 0.2
T = 40
HAS_TRACK = importlib.util.find_spec("eittrack_rs.track.auto") is not None
HAS_MULTI = importlib.util.find_spec("eittrack_rs.track.multi") is not None


@pytest.fixture(scope="module")
def model():
    mesh = et.disk_mesh(L, h0=H0)
    protocol = et.Protocol.adjacent(L)
    return mesh, protocol, et.ForwardModel(mesh, protocol)


@pytest.fixture(scope="module")
def data(model):
    """Absolute frames in the EIDORS layout (T, 256), the reference (256,), and the exact
    difference frames (T, 208) they calibrate to; slight noise keeps the HMMs' posteriors
    from being degenerate."""
    mesh, _, fwd = model
    rng = np.random.default_rng(11)
    angle = np.linspace(0.0, 2 * np.pi * 0.9, T)
    pts = 0.45 * np.c_[np.cos(angle), np.sin(angle)]
    elems = np.argmin(((mesh.centroids[None] - pts[:, None]) ** 2).sum(-1), axis=1)
    v0 = fwd.solve(1.0)
    v = fwd.dictionary(background=1.0, target=0.05)[elems]  # an insulating rod, like IIRC's
    v = v + 2e-4 * np.abs(v0).mean() * rng.standard_normal(v.shape)
    gain = rng.uniform(0.5, 2.0, v0.size) * rng.choice([-1.0, 1.0], v0.size)
    slots = eidors_adjacent_slots(L)
    frames = rng.uniform(-1.0, 1.0, (T, L * L))
    frames[:, slots] = gain * v
    ref = rng.uniform(-1.0, 1.0, L * L)
    ref[slots] = gain * v0
    return {"frames": frames, "ref": ref, "y": v - v0, "slots": slots}


def write_inputs(d, data) -> dict:
    """The same recording as .npy, .csv (also with a spreadsheet's byte-order mark), .mat
    (EIDORS's slots-by-frames) and .npz (in the protocol's order, 208 wide):
    ``{format: command-line arguments}``."""
    sio = pytest.importorskip("scipy.io")
    f, r, slots = data["frames"], data["ref"], data["slots"]
    np.save(d / "frames.npy", f)
    np.save(d / "ref.npy", r)
    np.savetxt(d / "frames.csv", f, delimiter=",")
    np.savetxt(d / "ref.csv", r[None], delimiter=",")
    (d / "bom.csv").write_text("\ufeff" + (d / "frames.csv").read_text(), encoding="utf-8")
    sio.savemat(d / "rec.mat", {"v_rotate": f.T, "v_reference": r[:, None]})
    np.savez(d / "rec.npz", frames=f[:, slots], ref=r[slots])
    return {
        "npy": [d / "frames.npy", "--reference", d / "ref.npy"],
        "csv": [d / "frames.csv", "--reference", d / "ref.csv"],
        "csv with a byte-order mark": [d / "bom.csv", "--reference", d / "ref.csv"],
        "mat": [d / "rec.mat", "--frames", "v_rotate", "--reference", "v_reference"],
        "npz": [d / "rec.npz", "--frames", "frames", "--reference", "ref"],
    }


def run(*args) -> int:
    return main(["track", *map(str, args), "--h0", str(H0)])


def positions(out) -> tuple[list[str], np.ndarray]:
    lines = (out / "positions.csv").read_text().strip().splitlines()
    return lines[0].split(","), np.array([[float(v) for v in s.split(",")] for s in lines[1:]])


def test_formats_give_the_same_positions(tmp_path, data, model, capsys):
    """.npy, .csv, .mat (256 slots) and .npz (208, protocol order) give byte-identical
    positions.csv, equal to ``track_jac`` on the exact difference frames to the 6 printed
    decimals (the calibration's rounding is ~1e-15 relative), the same elements, and a NaN
    spread (JAC has no posterior)."""
    mesh, protocol, _ = model
    inputs = write_inputs(tmp_path, data)
    texts = {}
    for fmt, args in inputs.items():
        out = tmp_path / f"out-{fmt.replace(' ', '-')}"
        assert run(*args, "--method", "jac", "--contrast", "insulating", "--out", out) == 0
        texts[fmt] = (out / "positions.csv").read_text()
        assert f"{T} frames tracked with jac" in capsys.readouterr().out
    assert len(set(texts.values())) == 1, "formats disagree"
    header, rows = positions(tmp_path / "out-npy")
    assert header == ["frame", "x", "y", "radius", "angle_rad", "element", "spread"]
    ref = et.track_jac(data["y"], mesh, protocol=protocol, contrast="insulating")
    np.testing.assert_array_equal(rows[:, 0], np.arange(T))
    np.testing.assert_allclose(rows[:, 1:3], ref.centers, atol=1e-6)
    np.testing.assert_array_equal(rows[:, 5].astype(np.int64), ref.path)
    assert np.isnan(rows[:, 6]).all()


def test_hmm_from_csv_matches_the_library(tmp_path, data, model):
    """The paper HMM through the CLI (CSV input) against ``track_hmm`` on the exact frames."""
    mesh, protocol, _ = model
    args = write_inputs(tmp_path, data)["csv"]
    out = tmp_path / "out"
    assert run(*args, "--method", "hmm", "--contrast", "insulating", "--out", out) == 0
    _, rows = positions(out)
    ref = et.track_hmm(data["y"], mesh, protocol=protocol, contrast="insulating")
    np.testing.assert_array_equal(rows[:, 5].astype(np.int64), ref.path)
    np.testing.assert_allclose(rows[:, 1:3], ref.centers, atol=1e-6)


# --------------------------------------------------------------------------- bad input


def _bad_inputs(d, data) -> dict:
    """{case: (command-line arguments, a fragment the one-line message must contain)}."""
    sio = pytest.importorskip("scipy.io")
    f, r = data["frames"], data["ref"]
    good = write_inputs(d, data)
    np.savetxt(d / "narrow.csv", f[:, :100], delimiter=",")
    lines = (d / "frames.csv").read_text().splitlines()
    lines[2] = lines[2].replace(lines[2].split(",")[4], "abc", 1)
    (d / "text.csv").write_text("\n".join(lines) + "\n")
    (d / "ragged.csv").write_text("\n".join([lines[0], lines[1] + ",1.0"]) + "\n")
    (d / "empty.csv").write_text("")
    (d / "comments.csv").write_text("# only a comment\n\n")
    np.save(d / "empty.npy", np.zeros((0, L * L)))
    (d / "garbage.npy").write_text("not an array")
    (d / "garbage.mat").write_text("not a mat file")
    (d / "strings.npy").write_bytes(b"")
    np.save(d / "strings.npy", np.array([["a"] * L * L]))
    np.savetxt(d / "two_refs.csv", np.vstack([r, r]), delimiter=",")
    nan_csv = f.copy()
    nan_csv[5, data["slots"][7]] = np.nan
    np.savetxt(d / "nan.csv", nan_csv, delimiter=",")
    (d / "adir.csv").mkdir()
    sio.savemat(d / "narrow.mat", {"frames": np.ones((100, 7)), "ref": np.ones((L * L, 1))})
    zero = r.copy()
    zero[data["slots"][13]] = 0.0
    np.save(d / "zero_ref.npy", zero)
    ref = ["--reference", d / "ref.csv"]
    return {
        "wrong width": ([d / "narrow.csv", *ref], "(40, 100)"),
        "wrong width in a .mat": ([d / "narrow.mat", "--frames", "frames", "--reference",
                                   "ref"], "'frames' has shape (100, 7)"),
        "text in a number column": ([d / "text.csv", *ref], "line 3: column 5 is 'abc'"),
        "ragged rows": ([d / "ragged.csv", *ref], "line 2: 257 values"),
        "non-finite kept channel": ([d / "nan.csv", *ref], "non-finite"),
        "empty csv": ([d / "empty.csv", *ref], "holds no frames"),
        "only comments": ([d / "comments.csv", *ref], "holds no frames"),
        "empty npy": ([d / "empty.npy", *ref], "no frames"),
        "not a .npy": ([d / "garbage.npy", *ref], "cannot read"),
        "not a .mat": ([d / "garbage.mat", "--frames", "a", "--reference", "b"],
                       "cannot read"),
        "strings in a .npy": ([d / "strings.npy", *ref], "not a numeric array"),
        "missing reference file": ([d / "frames.csv", "--reference", d / "nope.csv"],
                                   "does not exist"),
        "reference of two frames": ([d / "frames.csv", "--reference", d / "two_refs.csv"],
                                    "holds 2 frames"),
        "zero in the reference": ([d / "frames.npy", "--reference", d / "zero_ref.npy"],
                                  "zero at channel 13 (file slot"),
        "missing variable": ([good["npz"][0], "--frames", "frame", "--reference", "ref"],
                             "no variable 'frame'"),
        "missing reference variable": ([good["mat"][0], "--frames", "v_rotate",
                                        "--reference", "ref"], "v_reference"),
        "no --frames for a .mat": ([good["mat"][0], "--reference", "v_reference"],
                                   "--frames: required"),
        "--frames for a .csv": ([d / "frames.csv", "--frames", "x", *ref], "--frames:"),
        "a directory": ([d / "adir.csv", *ref], "is a directory"),
        "missing file": ([d / "absent.npy", *ref], "does not exist"),
        "unknown extension": ([d / "frames.txt", *ref], "extension '.txt'"),
        "--online without -": ([d / "frames.csv", "--online", *ref], "--online"),
        "- without --online": (["-", *ref], "--online"),
        "--lag without --online": ([d / "frames.csv", "--lag", "3", *ref], "--lag"),
        "--online with jac": (["-", "--online", "--method", "jac", *ref], "no online form"),
        "--animate with --online": (["-", "--online", "--animate", *ref], "--animate"),
        "--max-targets with hmm": ([d / "frames.csv", "--max-targets", "2", "--method", "hmm",
                                    *ref], "--max-targets"),
        "--presence without --max-targets": ([d / "frames.csv", "--presence", "path",
                                             *ref], "--presence"),
        "--max-targets online without --calibration": (["-", "--online", "--max-targets", "2",
                                                       *ref], "--calibration"),
        "--presence online": (["-", "--online", "--max-targets", "2", "--presence", "path",
                               "--calibration", d / "frames.csv", *ref], "--presence"),
        "--errors with hmm": ([d / "frames.csv", "--errors", "relative", "--method", "hmm",
                               *ref], "--errors"),
        "--errors with --online": (["-", "--online", "--errors", "relative", *ref], "--errors"),
        "--calibration offline": ([d / "frames.csv", "--calibration", d / "frames.csv", *ref],
                                  "--calibration"),
        "--calibration with hmm": (["-", "--online", "--method", "hmm", "--calibration",
                                    d / "frames.csv", *ref], "--calibration"),
        "--calibration not a row file": (["-", "--online", "--calibration", good["mat"][0],
                                          *ref], "--calibration"),
        "--calibration too narrow": (["-", "--online", "--calibration", d / "narrow.csv",
                                      *ref], "--calibration"),
    }  # fmt: skip


def test_bad_input_gives_one_line_and_status_1(tmp_path, data, capsys):
    """Each malformed input: exit status 1, one line on stderr naming the problem, no
    traceback (an uncaught exception would fail the test), and no --out written."""
    for case, (args, fragment) in _bad_inputs(tmp_path, data).items():
        out = tmp_path / "out"
        status = run(*args, "--out", out)
        err = capsys.readouterr().err
        lines = err.strip().splitlines()
        assert status == 1, (case, err)
        assert len(lines) == 1 and lines[0].startswith("eittrack track: error: "), (case, err)
        assert fragment in lines[0], (case, lines[0])
        assert not out.exists(), case


def test_bad_input_in_a_subprocess_has_no_traceback(tmp_path, data):
    """The same through the installed entry point: the message is the whole of stderr."""
    (tmp_path / "empty.csv").write_text("")
    np.save(tmp_path / "ref.npy", data["ref"])
    proc = eittrack(tmp_path / "empty.csv", "--reference", tmp_path / "ref.npy")
    assert proc.returncode == 1
    assert proc.stderr.startswith("eittrack track: error: ") and proc.stderr.count("\n") == 1


# --------------------------------------------------------------------------- --online


def eittrack(*args, stdin: str | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "eittrack_rs", "track", *map(str, args), "--h0", str(H0)],
        input=stdin,
        capture_output=True,
        text=True,
        timeout=300,
        env=dict(os.environ, MPLBACKEND="Agg"),
    )


def csv_lines(frames: np.ndarray) -> str:
    return "".join(",".join(repr(v) for v in row) + "\n" for row in frames.tolist())


def dense_hmm(y, mesh, protocol):
    """Filtered and smoothed marginals of the paper HMM by dense numpy recursions (not the
    Rust forward pass): P = (S + I)(D + I)^-1 from ``transition_matrix``, the stationary
    distribution in its closed form pi_j = (d_j + 1) / sum_k (d_k + 1), the paper emission."""
    P = et.transition_matrix(mesh).toarray()
    deg = (P > 0).sum(axis=0).astype(float)
    pi = deg / deg.sum()
    H = et.jac_matrix(et.ForwardModel(mesh, protocol).jacobian(1.0), DEFAULT_LAM)
    from eittrack_rs.track.paper_emission import paper_log_emission

    le = paper_log_emission(y @ H.T, np.log(pi), sign=-1.0)
    e = np.exp(le - le.max(axis=1, keepdims=True))
    alpha = np.zeros_like(e)
    a = pi * e[0]
    alpha[0] = a / a.sum()
    for t in range(1, len(e)):
        a = (P @ alpha[t - 1]) * e[t]
        alpha[t] = a / a.sum()
    beta = np.ones_like(e)
    for t in range(len(e) - 2, -1, -1):
        b = P.T @ (e[t + 1] * beta[t + 1])
        beta[t] = b / b.sum()
    gamma = alpha * beta
    return alpha, gamma / gamma.sum(axis=1, keepdims=True)


def online_rows(proc) -> np.ndarray:
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert lines[0] == "frame,x,y,element"
    return np.array([[float(v) for v in s.split(",")] for s in lines[1:]])


@pytest.mark.parametrize("lag, width", [(0, 256), (T, 208)])
def test_online_equals_the_offline_marginals(tmp_path, data, model, lag, width):
    """``- --online`` through a pipe (CSV lines on stdin, in the EIDORS layout or already in
    the protocol's order): each line is the most probable state of the dense numpy filtered
    marginals (lag 0) or smoothed marginals (lag >= T), and that state's centroid; one line
    per frame, in order."""
    mesh, protocol, _ = model
    keep = slice(None) if width == 256 else data["slots"]
    np.savetxt(tmp_path / "ref.csv", data["ref"][None, keep], delimiter=",")
    proc = eittrack(
        "-", "--online", "--method", "hmm", "--contrast", "insulating", "--lag", lag,
        "--reference", tmp_path / "ref.csv", stdin=csv_lines(data["frames"][:, keep]),
    )  # fmt: skip
    rows = online_rows(proc)
    filtered, smoothed = dense_hmm(data["y"], mesh, protocol)
    best = (filtered if lag == 0 else smoothed).argmax(axis=1)
    np.testing.assert_array_equal(rows[:, 0], np.arange(T))
    np.testing.assert_array_equal(rows[:, 3].astype(np.int64), best)
    np.testing.assert_allclose(rows[:, 1:3], mesh.centroids[best], atol=1e-6)


@pytest.mark.parametrize("errors", ["absolute", "relative"])
def test_online_with_calibration_is_et_track_at_full_lag(tmp_path, data, model, errors):
    """``- --online --calibration CAL`` with CAL the very frames then streamed and a lag of
    T: the likelihood tracker calibrated on them makes et.track's choices (``--errors``
    included), and its smoothed estimates are et.track's posterior means (1e-9 in the
    library, so equal to the printed 6 decimals); the element column indexes the tracker's
    state mesh."""
    from eittrack_rs.track.auto import track

    mesh, protocol, _ = model
    np.savetxt(tmp_path / "ref.csv", data["ref"][None], delimiter=",")
    np.savetxt(tmp_path / "cal.csv", data["frames"], delimiter=",")
    proc = eittrack(
        "-", "--online", "--contrast", "insulating", "--lag", T, "--errors", errors,
        "--calibration", tmp_path / "cal.csv", "--reference", tmp_path / "ref.csv",
        stdin=csv_lines(data["frames"]),
    )  # fmt: skip
    rows = online_rows(proc)
    ref = track(data["y"], mesh, protocol=protocol, contrast="insulating", errors=errors)
    np.testing.assert_array_equal(rows[:, 0], np.arange(T))
    np.testing.assert_allclose(rows[:, 1:3], ref.centers, atol=1e-6)
    assert rows[:, 3].max() < ref.state_mesh.n_elements
    assert ref.state_mesh.n_elements > mesh.n_elements


@pytest.mark.skipif(not HAS_MULTI, reason="et.track_multi (track/multi.py) is not merged yet")
def test_online_max_targets_is_the_online_multi_tracker(tmp_path, data, model):
    """``- --online --max-targets 2 --calibration CAL --lag 3`` through a pipe: the lines are
    those of ``et.OnlineMultiTracker`` calibrated on the same frames and fed them in the
    library, its last three frames from ``flush``: every frame answered once, in order,
    ``frame,,,`` where it finds no target."""
    mesh, protocol, _ = model
    np.savetxt(tmp_path / "ref.csv", data["ref"][None], delimiter=",")
    np.savetxt(tmp_path / "cal.csv", data["frames"], delimiter=",")
    proc = eittrack(
        "-", "--online", "--max-targets", 2, "--contrast", "insulating", "--lag", 3,
        "--calibration", tmp_path / "cal.csv", "--reference", tmp_path / "ref.csv",
        stdin=csv_lines(data["frames"]),
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert lines[0] == "frame,track,x,y"
    ot = et.OnlineMultiTracker(mesh, max_targets=2, lag=3, protocol=protocol, contrast="insulating")
    ot.calibrate(data["y"])
    est = [e for e in (ot.update(y) for y in data["y"]) if e is not None] + ot.flush()
    assert [e[0] for e in est] == list(range(T))
    want = [(frame, lab, *xy) for frame, centers, labels in est for lab, xy in zip(labels, centers)]
    got = [tuple(float(v) for v in s.split(",")) for s in lines[1:] if not s.endswith(",,,")]
    empty = [int(s.split(",")[0]) for s in lines[1:] if s.endswith(",,,")]
    assert empty == [frame for frame, _, labels in est if len(labels) == 0]
    np.testing.assert_allclose(np.array(got), np.array(want, dtype=float), atol=1e-6)
    assert len(lines) - 1 == len(want) + len(empty)


def _nan_in_a_kept_channel(data) -> str:
    f = data["frames"][5].copy()
    f[data["slots"][3]] = np.nan
    return csv_lines(f[None])


@pytest.mark.parametrize(
    "bad, message",
    [
        (lambda data: "1.0,2.0\n", "stdin line 6: 2 values; the first frame has 256"),
        (lambda data: "1.0,abc\n", "stdin line 6: column 2 is 'abc', not a number"),
        (_nan_in_a_kept_channel, "stdin line 6: expected finite values in the kept slots"),
    ],
)
def test_online_stops_at_a_malformed_line(tmp_path, data, bad, message):
    """A malformed sixth line: the five frames before it are all printed (the lag-2 window
    flushed), then one error line naming the input line, exit status 1."""
    np.savetxt(tmp_path / "ref.csv", data["ref"][None], delimiter=",")
    text = csv_lines(data["frames"][:5]) + bad(data) + csv_lines(data["frames"][6:])
    proc = eittrack(
        "-", "--online", "--method", "hmm", "--lag", 2, "--reference", tmp_path / "ref.csv",
        stdin=text,
    )  # fmt: skip
    assert proc.returncode == 1
    assert proc.stderr.count("\n") == 1 and message in proc.stderr, proc.stderr
    frames = [int(s.split(",")[0]) for s in proc.stdout.strip().splitlines()[1:]]
    assert frames == [0, 1, 2, 3, 4]


# --------------------------------------------------------------------------- --animate


def test_animation_frames_subsample_evenly():
    """All frames up to the bound; beyond it, the bound's count, first and last included,
    gaps differing by at most one frame."""
    np.testing.assert_array_equal(animation_frames(7, 10), np.arange(7))
    shown = animation_frames(1000, 120)
    assert len(shown) == 120 and shown[0] == 0 and shown[-1] == 999
    gaps = np.diff(shown)
    assert gaps.min() >= 8 and gaps.max() - gaps.min() <= 1


def test_animate_writes_a_gif_of_every_frame(tmp_path, data):
    """--animate with T = 12 frames: a GIF of 12 images beside positions.csv."""
    Image = pytest.importorskip("PIL.Image")
    d = tmp_path
    np.save(d / "f.npy", data["frames"][:12])
    np.save(d / "r.npy", data["ref"])
    out = d / "out"
    assert run(d / "f.npy", "--reference", d / "r.npy", "--method", "jac", "--animate",
               "--out", out) == 0  # fmt: skip
    with Image.open(out / "animation.gif") as im:
        assert im.format == "GIF" and im.n_frames == 12


# --------------------------------------------------------------------------- et.track


@pytest.mark.skipif(not HAS_TRACK, reason="et.track (track/auto.py) is not merged yet")
def test_default_method_is_et_track_with_its_spread(tmp_path, data, model):
    """No --method: ``et.track`` with its defaults; positions and spread equal the library's
    on the exact frames to the printed decimals, the spread non-negative and not all zero
    (a frame whose posterior sits on one state, all others below 1e-18 of it, has spread 0
    to the double); info.json holds the choices it made (``TrackResult.info``)."""
    from eittrack_rs.track.auto import track

    mesh, protocol, _ = model
    args = write_inputs(tmp_path, data)["npy"]
    out = tmp_path / "out"
    assert run(*args, "--contrast", "insulating", "--out", out) == 0
    _, rows = positions(out)
    ref = track(data["y"], mesh, protocol=protocol, contrast="insulating")
    np.testing.assert_allclose(rows[:, 1:3], ref.centers, atol=2e-6)
    np.testing.assert_allclose(rows[:, 6], ref.spread, atol=2e-6)
    assert (rows[:, 6] >= 0).all() and (rows[:, 6] > 0).mean() > 0.5
    info = json.loads((out / "info.json").read_text())
    assert set(info) == set(ref.info)
    assert info["errors"] == "absolute"


@pytest.mark.skipif(not HAS_TRACK, reason="et.track (track/auto.py) is not merged yet")
def test_relative_errors_are_et_tracks(tmp_path, data, model):
    """``--errors relative``: ``et.track(..., errors="relative")``'s positions."""
    from eittrack_rs.track.auto import track

    mesh, protocol, _ = model
    out = tmp_path / "out"
    args = write_inputs(tmp_path, data)["npy"]
    assert run(*args, "--contrast", "insulating", "--errors", "relative", "--out", out) == 0
    ref = track(data["y"], mesh, protocol=protocol, contrast="insulating", errors="relative")
    np.testing.assert_allclose(positions(out)[1][:, 1:3], ref.centers, atol=2e-6)
    assert json.loads((out / "info.json").read_text())["errors"] == "relative"


@pytest.mark.skipif(not HAS_MULTI, reason="et.track_multi (track/multi.py) is not merged yet")
@pytest.mark.parametrize("presence", [None, "path"])
def test_max_targets_writes_one_row_per_target(tmp_path, data, model, presence):
    """--max-targets 2 on one target: rows (frame, track, x, y) equal ``track_multi``'s, with
    its default presence (the marginal) and with --presence path."""
    from eittrack_rs.track.multi import track_multi

    mesh, protocol, _ = model
    args = write_inputs(tmp_path, data)["csv"]
    out = tmp_path / "out"
    extra = [] if presence is None else ["--presence", presence]
    assert run(*args, "--contrast", "insulating", "--max-targets", 2, *extra, "--out", out) == 0
    header, rows = positions(out)
    assert header[:4] == ["frame", "track", "x", "y"]
    ref = track_multi(
        data["y"],
        mesh,
        max_targets=2,
        protocol=protocol,
        contrast="insulating",
        presence=presence or "marginal",
    )
    want = [(t, lab, *xy) for t in range(T) for lab, xy in zip(ref.labels[t], ref.centers[t])]
    np.testing.assert_allclose(rows[:, :4], np.array(want, dtype=float).reshape(-1, 4), atol=2e-6)
