"""``eittrack experiment``: the paper's numerical experiment from the shell."""

from __future__ import annotations

import os
import shutil
import sys
import time

from ..experiment.config import ALL_METHODS, Config
from .args import float_list, method_list, positive_float, positive_int
from .output import check_replaceable, output_dir, partial_dir, staged_output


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
    e.add_argument(
        "--force",
        action="store_true",
        help="replace an existing non-empty --out whole (and discard an interrupted run's "
        "OUT.partial)",
    )
    e.add_argument(
        "--resume",
        action="store_true",
        help="continue an interrupted run: the tasks it finished (kept in OUT.partial beside "
        "--out) are not recomputed",
    )
    where = e.add_mutually_exclusive_group()
    where.add_argument(
        "--workers",
        type=positive_int,
        default=None,
        help="run on a local Dask cluster of this many single-threaded worker processes, "
        "started and stopped by the command (needs eittrack-rs[dask]); default in-process",
    )
    where.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="run on the existing Dask cluster at this scheduler address, e.g. "
        "tcp://HOST:8786 (needs eittrack-rs[dask])",
    )
    e.add_argument(
        "--chunk-size",
        type=positive_int,
        default=None,
        help="repetitions per task (default: by method and scenario, see docs/scale-out.md); "
        "the results do not depend on it",
    )
    e.add_argument("--no-progress", action="store_true", help="no progress bar")
    e.add_argument(
        "--scenario",
        choices=("single", "multi"),
        default="single",
        help="single: the paper's one target (default); multi: up to 3 targets that come and "
        "go, tracked by track_multi against two baselines (GOSPA, count, identity switches)",
    )


#: The options of the single-target scenario alone: the multi scenario runs track_multi
#: and its two baselines, with the baselines' own tuning (docs/multi-target.md).
SINGLE_ONLY = ("methods", "lam", "q", "r", "tune", "tune_seed", "tune_reps")


def _check_scenario(args) -> None:
    if args.scenario != "multi":
        return
    d = Config()
    given = [
        name
        for name in SINGLE_ONLY
        if getattr(args, name) != (None if name == "tune_seed" else getattr(d, name))
    ]
    if given:
        raise ValueError(
            f"--{given[0].replace('_', '-')}: an option of the single-target scenario; "
            "--scenario multi runs track_multi and its two baselines"
        )


def cmd_experiment(args) -> int:
    _check_scenario(args)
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
    run, write = _scenario(args.scenario)
    store = _store(args, cfg)
    try:
        res = _run(args, cfg, store, run)
    except KeyboardInterrupt:
        print(
            f"eittrack experiment: interrupted; {store.loaded + store.saved} finished tasks "
            f"kept in {store.path}: run the same command with --resume to continue",
            file=sys.stderr,
        )
        return 130
    except ImportError as e:
        print(f"eittrack experiment: error: {e}", file=sys.stderr)
        return 1
    # The final files appear together (staged, then renamed); only then are the finished
    # tasks dropped, so an interruption at any point leaves one of the two.
    with staged_output(args.out, args.force) as stage:
        paths = write(res, stage)
        with open(os.path.join(stage, "summary.md")) as fh:
            summary = fh.read()
    store.remove()
    print(summary)
    if store.loaded:
        print(f"resumed {store.loaded} of {res.tasks.tasks} tasks from {store.path}")
    print("wrote " + ", ".join(os.path.basename(p) for p in paths) + f" to {args.out}")
    return 0


def _scenario(name: str) -> tuple:
    """``(run, write)`` of a scenario: ``run(cfg, client, progress=, chunk_size=, store=)``
    returns results with ``timings`` and ``tasks``; ``write(results, out)`` writes every
    output file into ``out`` (summary.md among them) and returns their paths."""
    if name == "multi":
        from ..experiment.multi import run_multi
        from ..experiment.multi_report import write_multi

        return run_multi, write_multi
    from ..experiment.report import write_all
    from ..experiment.run import run

    return run, write_all


def _store(args, cfg: Config):
    """The directory of finished tasks beside ``--out``: continued with ``--resume``; a
    leftover one is discarded with ``--force`` and otherwise refused, never silently lost."""
    from ..experiment.tasks import Store

    path = partial_dir(args.out)
    if os.path.exists(path) and not args.resume:
        if not args.force:
            raise FileExistsError(
                f"{path!r} holds the finished tasks of an interrupted run; give --resume to "
                "continue it or --force to discard it"
            )
        shutil.rmtree(path)
    return Store(path, cfg, args.scenario)


def _run(args, cfg: Config, store, run):
    from ..experiment.distributed import connect

    t0 = time.perf_counter()
    with connect(args.scheduler, args.workers) as client:
        t1 = time.perf_counter()
        res = run(
            cfg, client, progress=not args.no_progress, chunk_size=args.chunk_size, store=store
        )
    if client is not None:
        res.timings["dask cluster start"] = t1 - t0
    res.timings["total run"] = time.perf_counter() - t0
    return res
