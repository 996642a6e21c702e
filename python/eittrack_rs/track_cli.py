"""``eittrack track``: track a target in a measurement file."""

from __future__ import annotations

LAYOUTS = ("eidors-adjacent-16",)
METHODS = ("hmm", "jac", "kf", "hmm-likelihood")


def add_track_parser(sub) -> None:
    from .cli import positive_float, writable_dir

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
    t.add_argument("--layout", choices=LAYOUTS, default=LAYOUTS[0], help="how the file orders its channels (default %(default)s)")
    t.add_argument("--contrast", choices=("conductive", "insulating"), default="conductive", help="the target's contrast (default %(default)s)")
    t.add_argument("--method", choices=METHODS, default="hmm", help="tracker (default %(default)s)")
    t.add_argument("--part", choices=("real", "abs"), default="real", help="part of complex data used (default %(default)s)")
    t.add_argument("--lam", type=positive_float, default=None, help="lambda of the reconstruction (default: the package default)")
    t.add_argument("--h0", type=positive_float, default=0.1, help="element size of the unit-disk model mesh (default %(default)g)")
    t.add_argument("--out", type=writable_dir, default="eittrack-track", help="output directory (default %(default)s)")


def cmd_track(args) -> int:
    import os

    import numpy as np
    import scipy.io

    from . import ForwardModel, Protocol, calibrate, disk_mesh, from_eidors_layout
    from . import track_hmm, track_jac, track_kalman
    from .plots import track_figure
    from .trackers import DEFAULT_LAM

    if not os.path.exists(args.file):
        raise ValueError(f"file: {args.file!r} does not exist")
    data = scipy.io.loadmat(args.file)
    for name in (args.frames, args.reference):
        if name not in data:
            names = sorted(k for k in data if not k.startswith("__"))
            raise ValueError(f"no variable {name!r} in {args.file}; it has {', '.join(names)}")
    frames = from_eidors_layout(data[args.frames], n_electrodes=16)
    ref = from_eidors_layout(data[args.reference], n_electrodes=16)
    ref = ref[0] if ref.ndim == 2 else ref
    frames = frames if frames.ndim == 2 else frames[None]
    mesh = disk_mesh(16, h0=args.h0)
    protocol = Protocol.adjacent(16)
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
    csv = os.path.join(args.out, "positions.csv")
    np.savetxt(
        csv,
        np.column_stack([np.arange(len(c)), c, radius, angle, res.path]),
        delimiter=",",
        header="frame,x,y,radius,angle_rad,element",
        comments="",
        fmt=["%d", "%.6f", "%.6f", "%.6f", "%.6f", "%d"],
    )
    png = track_figure(mesh, c, os.path.join(args.out, "trajectory.png"), title=args.method)
    turns = (angle[-1] - angle[0]) / (2 * np.pi)
    print(
        f"{len(c)} frames tracked with {args.method} ({args.contrast} target): "
        f"radius {radius.mean():.3f} +- {radius.std():.3f} (unit disk), "
        f"{turns:+.2f} turns; wrote {csv} and {png}"
    )
    return 0
