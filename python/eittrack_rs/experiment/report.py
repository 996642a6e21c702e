"""Writing an experiment's results: CSV, a markdown summary, figures and the configuration."""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import platform

import numpy as np

from .._core import __version__
from .config import config_dict
from .run import Results


def write_all(res: Results, out: str) -> list[str]:
    """Writes every output under ``out``; returns the paths written."""
    from .. import plots

    os.makedirs(out, exist_ok=True)
    paths = [
        write_csv(res, os.path.join(out, "results.csv")),
        write_summary(res, os.path.join(out, "summary.md")),
        write_config(res, os.path.join(out, "config.json")),
        plots.boxplots(res, os.path.join(out, "boxplots.png")),
        plots.mae_vs_snr(res, os.path.join(out, "mae_vs_snr.png")),
        plots.trajectory(res, os.path.join(out, "trajectory.png")),
    ]
    return paths


def write_csv(res: Results, path: str) -> str:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["rep", "snr_db", "method", "params", "mae"])
        for rep, snr, method, variant, mae in res.rows:
            w.writerow([rep, f"{snr:g}", method, variant, f"{mae:.10g}"])
    return path


def variants(res: Results) -> list[str]:
    return list(res.params)


def table(res: Results, variant: str) -> list[str]:
    cfg = res.config
    lines = [
        "| SNR (dB) | " + " | ".join(cfg.methods) + " |",
        "|---:|" + "---:|" * len(cfg.methods),
    ]
    for s in cfg.snrs:
        cells = []
        for m in cfg.methods:
            e = res.mae(m, s, variant)
            cells.append(f"{e.mean():.4f} / {np.median(e):.4f} / {e.std():.4f}")
        lines.append(f"| {s:g} | " + " | ".join(cells) + " |")
    return lines


def wins(res: Results, variant: str, method: str) -> list[str]:
    """How often ``method`` beats each other method on the same trajectory."""
    cfg = res.config
    others = [m for m in cfg.methods if m != method]
    lines = [
        "| SNR (dB) | " + " | ".join(f"{method} < {o}" for o in others) + " |",
        "|---:|" + "---:|" * len(others),
    ]
    for s in cfg.snrs:
        a = res.mae(method, s, variant)
        cells = [f"{np.mean(a < res.mae(o, s, variant)):.0%}" for o in others]
        lines.append(f"| {s:g} | " + " | ".join(cells) + " |")
    return lines


def write_summary(res: Results, path: str) -> str:
    cfg = res.config
    fwd, inv = res.meshes
    lines = [
        "# eittrack experiment",
        "",
        f"eittrack-rs {__version__}; forward mesh {fwd.n_elements} elements, inverse mesh "
        f"{inv.n_elements} elements, {cfg.n_electrodes} point electrodes, opposite drive / "
        f"adjacent measurement; {cfg.reps} repetitions x {cfg.frames} frames; seed {cfg.seed}.",
        "",
        "Mean / median / std of the per-repetition mean distance between the true and the "
        "estimated centre (unit disk radius = 1).",
        "",
        f"Error floor (always the inverse-mesh centroid nearest the truth): {res.floor:.4f}.",
    ]
    for v in variants(res):
        label = {
            "paper": f"paper-literal parameters (lambda = {cfg.lam:g}, q = {cfg.q:g}, "
            f"r = {cfg.r:g})",
            "tuned": f"parameters tuned per SNR and method on seed {cfg.tune_seed} "
            f"({cfg.tune_reps} repetitions)",
        }[v]
        lines += ["", f"## {label}", ""] + table(res, v)
        for m in [m for m in cfg.methods if m.startswith("hmm")]:
            if len(cfg.methods) > 1:
                lines += ["", f"How often {m} beats each method on the same trajectory:", ""]
                lines += wins(res, v, m)
        if v == "tuned":
            lines += ["", "Chosen parameters:", ""]
            for key, p in res.params[v].items():
                lines.append(f"- {key}: " + ", ".join(f"{k} = {p[k]:.3g}" for k in sorted(p)))
    lines += ["", *timings_section(res.timings, res.tasks)]
    if res.thread_seconds:
        parts = ", ".join(f"{k} {t:.3f}" for k, t in res.thread_seconds.items())
        lines += ["", f"Inside the fused pass, thread-seconds summed over threads: {parts}."]
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")
    return path


def timings_section(timings: dict, stats) -> list[str]:
    """A summary's timings (seconds by part) and what the task layer did (:class:`.Stats`)."""
    return [
        "## Timings (s)",
        "",
        *(f"- {k}: {t:.3f}" for k, t in timings.items()),
        "",
        stats.describe(),
    ]


def write_config(res: Results, path: str) -> str:
    d = {
        "eittrack_rs": __version__,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "config": config_dict(res.config),
        "mesh_elements": {"forward": res.meshes[0].n_elements, "inverse": res.meshes[1].n_elements},
        "params": res.params,
        "timings_s": res.timings,
        "fused_thread_seconds": res.thread_seconds,
        "tasks": dataclasses.asdict(res.tasks),
    }
    with open(path, "w") as f:
        json.dump(d, f, indent=2)
    return path
