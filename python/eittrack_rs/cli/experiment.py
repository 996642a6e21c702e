"""``eittrack experiment``: the paper's numerical experiment from the shell."""

from __future__ import annotations

import os
import time

from ..experiment.config import ALL_METHODS, Config
from .args import float_list, method_list, positive_float, positive_int
from .output import check_replaceable, output_dir, staged_output


def add_experiment_parser(sub) -> None:
    d = Config()
    e = sub.add_parser(
        "experiment",
        help="reproduce the paper's numerical experiment (section 4)",
        description="Simulate a target random-walking over a 293-element forward mesh, "
        "track it on a 153-element inverse mesh with each method at each SNR, and write "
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
        type=output_dir,
        default="eittrack-out",
        help="output directory (default %(default)s); written whole at the end, and an "
        "existing non-empty one is refused unless --force",
    )
    e.add_argument("--force", action="store_true", help="replace an existing non-empty --out whole")
    e.add_argument("--no-progress", action="store_true", help="no progress bar")
    e.add_argument(
        "--scenario",
        choices=("single", "multi"),
        default="single",
        help="single: the paper's one target (default); multi: up to 3 targets that come and "
        "go, tracked by track_multi against two baselines (GOSPA, count, identity switches)",
    )


def cmd_experiment(args) -> int:
    from ..experiment import report
    from ..experiment.run import run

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
    check_replaceable(args.out, args.force)
    if args.scenario == "multi":
        return _multi(cfg, args)
    t0 = time.perf_counter()
    res = run(cfg, progress=not args.no_progress)
    res.timings["total run"] = time.perf_counter() - t0
    with staged_output(args.out, args.force) as stage:
        paths = report.write_all(res, stage)
        with open(os.path.join(stage, "summary.md")) as fh:
            summary = fh.read()
    print(summary)
    print("wrote " + ", ".join(os.path.basename(p) for p in paths) + f" to {args.out}")
    return 0


def _multi(cfg: Config, args) -> int:
    from ..experiment.multi import run_multi, sample_trajectory
    from ..experiment.multi_report import write_multi

    setup, rows = run_multi(cfg, progress=not args.no_progress)
    sample = sample_trajectory(setup, len(cfg.snrs) // 2)
    with staged_output(args.out, args.force) as stage:
        paths = write_multi(cfg, rows, sample, stage)
        with open(os.path.join(stage, "summary.md")) as fh:
            summary = fh.read()
    print(summary)
    print("wrote " + ", ".join(os.path.basename(p) for p in paths) + f" to {args.out}")
    return 0
