"""``eittrack track``: track a target in a measurement file, or online from standard input."""

from __future__ import annotations

from .args import positive_float, positive_int
from .output import check_replaceable, output_dir, staged_output

LAYOUTS = ("eidors-adjacent-16",)
METHODS = ("track", "hmm", "jac", "kf", "hmm-likelihood")
ONLINE_METHODS = ("track", "hmm")
N_ELECTRODES = 16
ANIMATION_FRAMES = 120


def add_track_parser(sub) -> None:
    t = sub.add_parser(
        "track",
        help="track a target in a measurement file (.mat, .npz, .npy, .csv) or from stdin",
        description="Read absolute frames and a reference (empty-tank) frame, map them to "
        "the protocol Protocol.adjacent(16), calibrate them against the model "
        "(y = v0 (f - r) / r), track the target and write positions.csv and trajectory.png "
        "(and animation.gif with --animate; info.json, the choices et.track made, with "
        "--method track) to --out. A frame has 256 values (the EIDORS "
        "adjacent layout, mapped) or 208 (already in the protocol's order). With FILE '-' "
        "and --online, frames are read from standard input, one CSV line per frame, and one "
        "position line per frame is printed as it goes.",
    )
    t.add_argument(
        "file",
        metavar="FILE",
        help=".mat or .npz: variables named by --frames and --reference; .npy or .csv: the "
        "frames, one per row (CSV: comma-separated numbers, no header, '#' comments); "
        "'-' with --online: standard input",
    )
    t.add_argument(
        "--frames",
        metavar="VAR",
        help="the variable holding the frames (.mat, .npz only): (256, T) as EIDORS stores "
        "it, (T, 256), (T, 208) or (208, T)",
    )
    t.add_argument(
        "--reference",
        required=True,
        metavar="VAR|FILE",
        help="the reference (empty-tank) frame: a variable of FILE for .mat/.npz; otherwise "
        "a .npy or .csv file holding it as one row (256 or 208 values)",
    )
    t.add_argument(
        "--layout",
        choices=LAYOUTS,
        default=LAYOUTS[0],
        help="how the file orders its channels (default %(default)s: 256-value frames are "
        "EIDORS slots 16 i + j, stimulation i, measurement j; 208-value frames are already "
        "in the protocol's order)",
    )
    t.add_argument(
        "--contrast",
        choices=("conductive", "insulating"),
        default="conductive",
        help="the target's contrast (default %(default)s)",
    )
    t.add_argument(
        "--method",
        choices=METHODS,
        default="track",
        help="tracker (default %(default)s: et.track, the likelihood HMM with its automatic "
        "state mesh and step, whose posterior gives the spread column); hmm: the paper's "
        "HMM; jac, kf: one-step reconstruction, Kalman filter; hmm-likelihood: track_hmm "
        "with the likelihood emission. With --online: track or hmm",
    )
    t.add_argument(
        "--errors",
        choices=("absolute", "relative"),
        default="absolute",
        help="et.track's error model (--method track, offline or --online --calibration; "
        "default %(default)s): "
        "relative weighs each channel by 1/|v0|, the model's empty-tank voltage, as the "
        "calibration's per-channel relative model errors suggest",
    )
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
        help="lambda of the reconstruction used by jac and hmm (default: the package default)",
    )
    t.add_argument(
        "--h0",
        type=positive_float,
        default=0.1,
        help="element size of the unit-disk model mesh (default %(default)g)",
    )
    t.add_argument(
        "--animate",
        action="store_true",
        help=f"also write animation.gif: the estimate and a circle of radius spread moving "
        f"over the mesh (at most {ANIMATION_FRAMES} frames: longer sequences are shown at "
        "evenly spaced frames, the first and last included)",
    )
    t.add_argument(
        "--online",
        action="store_true",
        help="read frames from standard input (FILE '-'), one CSV line per frame, and print "
        "'frame,x,y,element' per frame as it goes (a header line first; flushed per line; "
        "with --max-targets 'frame,track,x,y', a line per target found, or 'frame,,,' for "
        "a frame without any). A malformed line stops the command: the frames before it "
        "are all printed, then one error line on stderr and exit status 1",
    )
    t.add_argument(
        "--lag",
        type=int,
        default=0,
        help="with --online: print the fixed-lag smoothed estimate of frame t - LAG when "
        "frame t arrives, the last LAG at the end of input (default 0: filtered estimates)",
    )
    t.add_argument(
        "--calibration",
        default=None,
        metavar="CAL",
        help="with --online and --method track: a .npy or .csv file of recorded frames (one "
        "per row, as on standard input, the same --reference) from which the likelihood "
        "tracker takes et.track's choices for them (state-mesh resolution, step, noise and "
        "mismatch: OnlineTracker.calibrate); the positions are then posterior means and "
        "element indexes that tracker's state mesh; with --max-targets, the several-target "
        "tracker's (OnlineMultiTracker.calibrate: track_multi on them). Without it, "
        "--online tracks one target with the paper's emission (it has nothing to "
        "calibrate)",
    )
    t.add_argument(
        "--max-targets",
        type=positive_int,
        default=None,
        metavar="K",
        help="track up to K targets with et.track_multi; positions.csv then has one row per "
        "target per frame, with a track column (the target's identity); with --online (and "
        "--calibration) et.OnlineMultiTracker, its lines 'frame,track,x,y'",
    )
    t.add_argument(
        "--presence",
        choices=("path", "marginal"),
        default=None,
        help="with --max-targets, offline: a target is present where its marginal posterior of "
        "presence exceeds 1/2 (marginal, the default: the Bayes decision for counting "
        "frames right) or where its track's Viterbi path is (path: fewer of the weak "
        "targets at low SNR; docs/multi-target.md)",
    )
    t.add_argument(
        "--out",
        type=output_dir,
        default="eittrack-track",
        help="output directory (default %(default)s; not used with --online); written whole "
        "at the end, and an existing non-empty one is refused unless --force",
    )
    t.add_argument("--force", action="store_true", help="replace an existing non-empty --out whole")


def _check_options(args) -> None:
    """Option combinations that make no sense, refused before any work."""
    if (args.file == "-") != args.online:
        raise ValueError(
            "--online: reads frames from standard input; give FILE as '-' with --online "
            "(and a file without it)"
        )
    if args.lag < 0 or (args.lag and not args.online):
        raise ValueError(f"--lag: a non-negative integer used with --online, got {args.lag}")
    if args.online and args.method not in ONLINE_METHODS:
        raise ValueError(
            f"--method: {args.method} has no online form; with --online choose "
            f"{' or '.join(ONLINE_METHODS)}"
        )
    if args.calibration is not None and not (args.online and args.method == "track"):
        raise ValueError(
            "--calibration: sets up the online likelihood tracker; only with "
            "--online and --method track"
        )
    if args.max_targets is not None and args.method != "track":
        raise ValueError("--max-targets: uses et.track_multi; not with another --method")
    if args.max_targets is not None and args.online and args.calibration is None:
        raise ValueError(
            "--max-targets with --online: the online tracker takes its noise, mismatch and "
            "step from recorded frames; give them with --calibration"
        )
    if args.presence is not None and (args.max_targets is None or args.online):
        raise ValueError(
            "--presence: where et.track_multi's targets are; only with --max-targets, offline"
        )
    if args.errors != "absolute" and (
        args.method != "track"
        or args.max_targets is not None
        or (args.online and args.calibration is None)
    ):
        raise ValueError(
            "--errors: et.track's error model; only with --method track, offline or "
            "--online with --calibration"
        )
    if args.animate and (args.online or args.max_targets is not None):
        raise ValueError("--animate: draws one offline track; not with --online or --max-targets")


def _model(args):
    from ..model import ForwardModel, Protocol, disk_mesh

    mesh = disk_mesh(N_ELECTRODES, h0=args.h0)
    protocol = Protocol.adjacent(N_ELECTRODES)
    return mesh, protocol, ForwardModel(mesh, protocol)


def _track(args, y, mesh, protocol):
    """The chosen tracker's result and the spread per frame (NaN where it has none)."""
    import numpy as np

    from ..model.reconstruction import DEFAULT_LAM
    from ..track import track_hmm, track_jac, track_kalman

    lam = DEFAULT_LAM if args.lam is None else args.lam
    if args.method == "track":
        from ..track.auto import track

        res = track(y, mesh, protocol=protocol, contrast=args.contrast, errors=args.errors)
    elif args.method == "jac":
        res = track_jac(y, mesh, lam=lam, protocol=protocol, contrast=args.contrast)
    elif args.method == "kf":
        res = track_kalman(y, mesh, protocol=protocol, contrast=args.contrast)
    else:
        emission = "likelihood" if args.method == "hmm-likelihood" else "paper"
        res = track_hmm(
            y, mesh, lam=lam, protocol=protocol, contrast=args.contrast, emission=emission
        )
    spread = getattr(res, "spread", None)
    spread = np.full(len(res.centers), np.nan) if spread is None else np.asarray(spread)
    return res, spread


def cmd_track(args) -> int:
    _check_options(args)
    if args.online:
        from .online import run_online

        mesh, protocol, fwd = _model(args)
        return run_online(args, mesh, protocol, fwd)
    check_replaceable(args.out, args.force)

    from ..io import calibrate
    from ..io.files import read_frames

    frames, ref = read_frames(args.file, args.frames, args.reference)
    ref.check_divisible(args.part)
    mesh, protocol, fwd = _model(args)
    y = calibrate(frames, ref.frame, fwd, part=args.part)
    if args.max_targets is not None:
        from .multi import write_multi

        return write_multi(args, y, mesh, protocol)
    res, spread = _track(args, y, mesh, protocol)
    return _write(args, mesh, res, spread)


def _plain(x):
    """numpy scalars and arrays in ``TrackResult.info`` as JSON numbers and lists."""
    import numpy as np

    return x.tolist() if isinstance(x, (np.ndarray, np.generic)) else str(x)


def _write(args, mesh, res, spread) -> int:
    import json
    import os

    import numpy as np

    from ..plots import track_animation, track_figure

    c = res.centers
    angle = np.unwrap(np.arctan2(c[:, 1], c[:, 0]))
    radius = np.hypot(c[:, 0], c[:, 1])
    info = getattr(res, "info", None)
    names = ["positions.csv", "trajectory.png"] + (["animation.gif"] if args.animate else [])
    names += ["info.json"] if info else []
    with staged_output(args.out, args.force) as stage:
        np.savetxt(
            os.path.join(stage, names[0]),
            np.column_stack([np.arange(len(c)), c, radius, angle, res.path, spread]),
            delimiter=",",
            header="frame,x,y,radius,angle_rad,element,spread",
            comments="",
            fmt=["%d", "%.6f", "%.6f", "%.6f", "%.6f", "%d", "%.6g"],
        )
        track_figure(mesh, c, os.path.join(stage, names[1]), title=args.method)
        if args.animate:
            track_animation(
                mesh, c, spread, os.path.join(stage, names[2]), max_frames=ANIMATION_FRAMES
            )
        if info:
            with open(os.path.join(stage, names[-1]), "w", encoding="utf-8") as fh:
                json.dump(info, fh, indent=1, default=_plain)
    turns = (angle[-1] - angle[0]) / (2 * np.pi)
    steps = np.sign(angle[-1] - angle[0]) * np.diff(angle)
    monotone = f", {np.mean(steps >= -0.01):.0%} of steps monotone" if steps.size else ""
    error_bar = f", spread {np.mean(spread):.3f}" if np.isfinite(spread).all() else ""
    print(
        f"{len(c)} frames tracked with {args.method} ({args.contrast} target): "
        f"radius {radius.mean():.3f} +- {radius.std():.3f} (unit disk), "
        f"{turns:+.2f} turns{monotone}{error_bar}; wrote "
        + " and ".join(os.path.join(args.out, n) for n in names)
    )
    return 0
