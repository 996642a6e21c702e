"""The ``eittrack`` command: the paper's experiment, tracking from a measurement file, and a
forward-model demo."""

from __future__ import annotations

import argparse
import os
import sys
import time


class OneLineParser(argparse.ArgumentParser):
    """Bad arguments give one line on stderr and exit status 2, not a usage dump."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


def float_list(text: str) -> tuple:
    try:
        values = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated numbers, got {text!r}"
        ) from None
    if not values:
        raise argparse.ArgumentTypeError("expected at least one number")
    return values


def positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {v}")
    return v


def positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
    if not v > 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {v}")
    return v


def method_list(text: str) -> tuple:
    from .experiment import ALL_METHODS

    methods = tuple(m.strip() for m in text.split(",") if m.strip())
    bad = [m for m in methods if m not in ALL_METHODS]
    if bad or not methods:
        raise argparse.ArgumentTypeError(
            f"unknown method(s) {bad or text!r}; choose from {', '.join(ALL_METHODS)}"
        )
    return methods


def writable_dir(path: str) -> str:
    try:
        os.makedirs(path, exist_ok=True)
        probe = os.path.join(path, ".eittrack-write-test")
        with open(probe, "w"):
            pass
        os.remove(probe)
    except OSError as e:
        raise argparse.ArgumentTypeError(f"cannot write to {path!r}: {e.strerror}") from None
    return path


def build_parser() -> argparse.ArgumentParser:
    from . import __version__
    from .experiment import ALL_METHODS, Config

    p = OneLineParser(
        prog="eittrack",
        description="Track a moving target on a conductive surface from EIT voltage frames "
        "(JAC, Kalman filter and the HMM of Huuhtanen, Lankinen and Jung).",
    )
    p.add_argument("--version", action="version", version=f"eittrack-rs {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=OneLineParser)

    d = Config()
    e = sub.add_parser(
        "experiment",
        help="reproduce the paper's numerical experiment (section 4)",
        description="Simulate a target random-walking over a 287-ish element forward mesh, "
        "track it on a 152-ish element inverse mesh with each method at each SNR, and write "
        "results.csv, summary.md, boxplots.png (the paper's Fig. 3), mae_vs_snr.png (Fig. 4), "
        "trajectory.png and config.json to --out. Defaults are the paper's setup.",
    )
    e.add_argument(
        "--reps", type=positive_int, default=d.reps, help="repetitions (default %(default)s)"
    )
    e.add_argument(
        "--frames",
        type=positive_int,
        default=d.frames,
        help="frames per repetition (default %(default)s)",
    )
    e.add_argument(
        "--snr",
        type=float_list,
        default=d.snrs,
        help="comma-separated SNRs in dB (default 100,80,60,40,20)",
    )
    e.add_argument(
        "--methods",
        type=method_list,
        default=d.methods,
        help=f"comma-separated, from {', '.join(ALL_METHODS)} (default jac,kf,hmm: the paper's; "
        "hmm is always the paper-literal method)",
    )
    e.add_argument(
        "--lam",
        type=positive_float,
        default=d.lam,
        help="lambda of the one-step reconstruction H (default %(default)g; "
        "the paper does not state it)",
    )
    e.add_argument(
        "--q",
        type=positive_float,
        default=d.q,
        help="Kalman state noise variance (default %(default)g, the paper's)",
    )
    e.add_argument(
        "--r",
        type=positive_float,
        default=d.r,
        help="Kalman measurement noise variance (default %(default)g, the paper's)",
    )
    e.add_argument(
        "--tune",
        action="store_true",
        help="also pick lambda (JAC, HMM) and q/r (Kalman) per SNR on a separate tuning seed, "
        "and report both",
    )
    e.add_argument(
        "--tune-seed", type=int, default=None, help="seed of the tuning data (default: --seed + 1)"
    )
    e.add_argument(
        "--tune-reps",
        type=positive_int,
        default=d.tune_reps,
        help="repetitions used for tuning (default %(default)s)",
    )
    e.add_argument(
        "--seed",
        type=int,
        default=d.seed,
        help="seed of the evaluation data; the same seed repeats a run bit for bit "
        "(default %(default)s)",
    )
    e.add_argument(
        "--quick",
        action="store_true",
        help="a run of seconds for a first look: 5 repetitions x 100 frames",
    )
    e.add_argument(
        "--out",
        type=writable_dir,
        default="eittrack-out",
        help="output directory (default %(default)s)",
    )
    e.add_argument("--no-progress", action="store_true", help="no progress bar")

    f = sub.add_parser("forward", help="print forward voltages for the paper's setup (a demo)")
    f.add_argument(
        "--h0",
        type=positive_float,
        default=0.15,
        help="distmesh element size (default %(default)g: ~290 elements)",
    )
    f.add_argument(
        "--electrodes",
        type=positive_int,
        default=16,
        help="number of electrodes (default %(default)s)",
    )

    from .track_cli import add_track_parser

    add_track_parser(sub)
    return p


def cmd_experiment(args) -> int:
    from . import report
    from .experiment import Config, run

    cfg = Config(
        reps=5 if args.quick else args.reps,
        frames=100 if args.quick else args.frames,
        snrs=args.snr,
        methods=args.methods,
        lam=args.lam,
        q=args.q,
        r=args.r,
        seed=args.seed,
        tune=args.tune,
        tune_seed=args.seed + 1 if args.tune_seed is None else args.tune_seed,
        tune_reps=min(args.tune_reps, 5) if args.quick else args.tune_reps,
    )
    t0 = time.perf_counter()
    res = run(cfg, progress=not args.no_progress)
    res.timings["total run"] = time.perf_counter() - t0
    paths = report.write_all(res, args.out)
    with open(os.path.join(args.out, "summary.md")) as fh:
        print(fh.read())
    print("wrote " + ", ".join(os.path.basename(p) for p in paths) + f" to {args.out}")
    return 0


def cmd_forward(args) -> int:
    import numpy as np

    from . import ForwardModel, Protocol, disk_mesh

    mesh = disk_mesh(args.electrodes, h0=args.h0)
    fwd = ForwardModel(mesh, Protocol.opposite_adjacent(args.electrodes))
    v = fwd.solve(1.0)
    print(f"{mesh!r}; {fwd.protocol!r}")
    print("empty-surface voltages (first drive pattern), sigma = 1 S/m:")
    print(np.array2string(v[: len(fwd.protocol.meas_pairs[0])], precision=6))
    j = fwd.jacobian(1.0)
    print(f"Jacobian {j.shape}, |J|_max = {np.abs(j).max():.4g}")
    return 0


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    try:
        if args.command == "experiment":
            return cmd_experiment(args)
        if args.command == "forward":
            return cmd_forward(args)
        from .track_cli import cmd_track

        return cmd_track(args)
    except (ValueError, TypeError, OSError, KeyError) as e:
        print(f"eittrack {args.command}: error: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
