"""``eittrack track``: track a target in a measurement file."""

from __future__ import annotations

from .args import positive_float
from .output import check_replaceable, output_dir, staged_output

LAYOUTS = ("eidors-adjacent-16",)
METHODS = ("hmm", "jac", "kf", "hmm-likelihood")
N_ELECTRODES = 16


def add_track_parser(sub) -> None:
    t = sub.add_parser(
        "track",
        help="track a target in a measurement file (.mat)",
        description="Read absolute frames and a reference (empty-tank) frame from a MATLAB "
        "file, map them to the protocol, calibrate them against the model, track the target "
        "and write positions.csv and trajectory.png to --out.",
    )
    t.add_argument("file", help="a MATLAB .mat file (scipy.io.loadmat)")
    t.add_argument("--frames", required=True, help="variable holding the frames")
    t.add_argument("--reference", required=True, help="variable holding the reference frame")
    t.add_argument(
        "--layout",
        choices=LAYOUTS,
        default=LAYOUTS[0],
        help="how the file orders its channels (default %(default)s)",
    )
    t.add_argument(
        "--contrast",
        choices=("conductive", "insulating"),
        default="conductive",
        help="the target's contrast (default %(default)s)",
    )
    t.add_argument("--method", choices=METHODS, default="hmm", help="tracker (default %(default)s)")
    t.add_argument(
        "--part",
        choices=("real", "abs"),
        default="real",
        help="part of complex data used (default %(default)s)",
    )
    t.add_argument(
        "--lam",
        type=positive_float,
        default=None,
        help="lambda of the reconstruction (default: the package default)",
    )
    t.add_argument(
        "--h0",
        type=positive_float,
        default=0.1,
        help="element size of the unit-disk model mesh (default %(default)g)",
    )
    t.add_argument(
        "--out",
        type=output_dir,
        default="eittrack-track",
        help="output directory (default %(default)s); written whole at the end, and an "
        "existing non-empty one is refused unless --force",
    )
    t.add_argument("--force", action="store_true", help="replace an existing non-empty --out whole")


def _load_mat(path: str) -> dict:
    """``scipy.io.loadmat``, with a one-line error for a file that is not a readable .mat."""
    import os

    import scipy.io

    if not os.path.exists(path):
        raise ValueError(f"file: {path!r} does not exist")
    try:
        return scipy.io.loadmat(path)
    except NotImplementedError as e:  # MATLAB v7.3 (HDF5) files
        raise ValueError(f"file: cannot read {path!r}: {e}") from None
    except (scipy.io.matlab.MatReadError, ValueError, OSError, EOFError) as e:
        raise ValueError(f"file: cannot read {path!r} as a MATLAB .mat file: {e}") from None


def _read_layout(data: dict, name: str, option: str, path: str):
    """Variable ``name`` of ``data`` mapped from the EIDORS layout: ``(T, 208)``.

    Every failure is a one-line ``ValueError`` naming the option and the variable.
    """
    import numpy as np

    from ..io import from_eidors_layout

    if name not in data:
        names = sorted(k for k in data if not k.startswith("__"))
        raise ValueError(
            f"{option}: no variable {name!r} in {path}; it has {', '.join(names) or 'none'}"
        )
    x = np.asarray(data[name])
    n_slots = N_ELECTRODES * N_ELECTRODES
    if x.dtype.kind not in "iufc":
        raise ValueError(
            f"{option}: variable {name!r} is not a numeric array (read as dtype {x.dtype}, "
            f"shape {x.shape})"
        )
    if x.ndim > 2 or n_slots not in x.shape:
        raise ValueError(
            f"{option}: variable {name!r} has shape {x.shape}; layout "
            f"eidors-adjacent-{N_ELECTRODES} needs {n_slots} slots per frame: "
            f"({n_slots}, T) as EIDORS stores it, (T, {n_slots}) or ({n_slots},)"
        )
    try:
        out = from_eidors_layout(x, n_electrodes=N_ELECTRODES)
    except (ValueError, TypeError) as e:
        msg = str(e)
        msg = msg[3:] if msg.startswith("x: ") else msg
        raise ValueError(f"{option}: variable {name!r}: {msg}") from None
    return out if out.ndim == 2 else out[None]


def _check_reference(ref, name: str, part: str) -> None:
    """A reference channel that is zero (or too small to divide by) names its EIDORS slot."""
    import numpy as np

    from ..io.eidors import eidors_adjacent_slots

    rr = np.real(ref) if part == "real" else np.abs(ref)
    tol = 1e-12 * float(np.median(np.abs(rr)))  # the same test as calibrate()
    bad = np.flatnonzero(np.abs(rr) <= tol)
    if bad.size:
        k = int(bad[0])
        slot = int(eidors_adjacent_slots(N_ELECTRODES)[k])
        stim, meas = divmod(slot, N_ELECTRODES)
        raise ValueError(
            f"--reference: variable {name!r} is zero at channel {k} (file slot {slot}: "
            f"stimulation {stim}, measurement {meas}; value {float(rr[k])!r} with "
            f"--part {part}); {bad.size} such channel(s); cannot normalise by it"
        )


def cmd_track(args) -> int:
    import os

    import numpy as np

    from ..io import calibrate
    from ..model import ForwardModel, Protocol, disk_mesh
    from ..model.reconstruction import DEFAULT_LAM
    from ..plots import track_figure
    from ..track import track_hmm, track_jac, track_kalman

    check_replaceable(args.out, args.force)
    data = _load_mat(args.file)
    frames = _read_layout(data, args.frames, "--frames", args.file)
    ref = _read_layout(data, args.reference, "--reference", args.file)
    if ref.shape[0] != 1:
        raise ValueError(
            f"--reference: variable {args.reference!r} holds {ref.shape[0]} frames; expected "
            "one reference frame, (256,) or (256, 1)"
        )
    ref = ref[0]
    _check_reference(ref, args.reference, args.part)
    mesh = disk_mesh(N_ELECTRODES, h0=args.h0)
    protocol = Protocol.adjacent(N_ELECTRODES)
    y = calibrate(frames, ref, ForwardModel(mesh, protocol), part=args.part)
    lam = DEFAULT_LAM if args.lam is None else args.lam
    if args.method == "jac":
        res = track_jac(y, mesh, lam=lam, protocol=protocol, contrast=args.contrast)
    elif args.method == "kf":
        res = track_kalman(y, mesh, protocol=protocol, contrast=args.contrast)
    else:
        emission = "likelihood" if args.method == "hmm-likelihood" else "paper"
        res = track_hmm(
            y, mesh, lam=lam, protocol=protocol, contrast=args.contrast, emission=emission
        )
    c = res.centers
    angle = np.unwrap(np.arctan2(c[:, 1], c[:, 0]))
    radius = np.hypot(c[:, 0], c[:, 1])
    with staged_output(args.out, args.force) as stage:
        np.savetxt(
            os.path.join(stage, "positions.csv"),
            np.column_stack([np.arange(len(c)), c, radius, angle, res.path]),
            delimiter=",",
            header="frame,x,y,radius,angle_rad,element",
            comments="",
            fmt=["%d", "%.6f", "%.6f", "%.6f", "%.6f", "%d"],
        )
        track_figure(mesh, c, os.path.join(stage, "trajectory.png"), title=args.method)
    csv = os.path.join(args.out, "positions.csv")
    png = os.path.join(args.out, "trajectory.png")
    turns = (angle[-1] - angle[0]) / (2 * np.pi)
    steps = np.sign(angle[-1] - angle[0]) * np.diff(angle)
    monotone = f", {np.mean(steps >= -0.01):.0%} of steps monotone" if steps.size else ""
    print(
        f"{len(c)} frames tracked with {args.method} ({args.contrast} target): "
        f"radius {radius.mean():.3f} +- {radius.std():.3f} (unit disk), "
        f"{turns:+.2f} turns{monotone}; wrote {csv} and {png}"
    )
    return 0
