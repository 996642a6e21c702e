"""Files of ``eittrack experiment --scenario multi``: results.csv, summary.md, boxplots.png
(GOSPA per SNR and method), trajectory.png (one colour per track identity), config.json.

results.csv holds only what the seed determines (a run on any cluster, chunking or resume
writes the same bytes); the seconds per sequence go to summary.md, the run's timings to
summary.md and config.json."""

from __future__ import annotations

import csv
import dataclasses
import json
import os

import numpy as np

from .config import config_dict
from .metrics import SequenceMetrics
from .report import timings_section

FIELDS = list(SequenceMetrics.__dataclass_fields__)


def _mean(rows, key):
    return float(np.mean([r[4][key] for r in rows])) if rows else float("nan")


def summary(res) -> str:
    cfg, rows = res.config, res.rows
    snrs = sorted({r[1] for r in rows}, reverse=True)
    methods = list(dict.fromkeys(r[2] for r in rows if r[3] is None))
    out = [
        "# Multi-target scenario (issue 12)",
        "",
        f"{cfg.reps} repetitions x {cfg.frames} frames per cell; up to 3 targets, birth 0.01, "
        "death 0.005 per frame; GOSPA p = 2, c = 0.3, alpha = 2 (parts: mean of each term "
        "of GOSPA^2).",
        "",
        "| SNR | method | GOSPA | localisation | missed | false | count right | "
        "switches / track / 100 frames | s / sequence |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for s in snrs:
        for m in methods:
            sel = [r for r in rows if r[1] == s and r[2] == m and r[3] is None]
            vals = [_mean(sel, k) for k in FIELDS[:6]]
            secs = float(np.mean([r[5] for r in sel]))
            out.append(
                f"| {s:g} | {m} | "
                + " | ".join(f"{v:.4f}" for v in vals[:4])
                + f" | {vals[4]:.3f} | {vals[5]:.2f} | {secs:.2f} |"
            )
    pair = [r for r in rows if r[3] is not None]
    if pair:
        out += [
            "",
            "## Two targets held apart by d (track-multi)",
            "",
            "| SNR | d | GOSPA | count right |",
            "|---|---|---|---|",
        ]
        for s in snrs:
            for d in sorted({r[3] for r in pair}):
                sel = [r for r in pair if r[1] == s and r[3] == d]
                out.append(
                    f"| {s:g} | {d:g} | {_mean(sel, 'gospa'):.4f} | "
                    f"{_mean(sel, 'count_right'):.3f} |"
                )
    if res.jac_params:
        tuned = ", ".join(f"{s:g} dB ({f:g}, {lam:g})" for s, (f, lam) in res.jac_params.items())
        out += ["", f"jac-peaks (frac, lambda) tuned per SNR on seed {cfg.tune_seed}: {tuned}."]
    out += ["", *timings_section(res.timings, res.tasks)]
    return "\n".join(out) + "\n"


def boxplots(rows, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    snrs = sorted({r[1] for r in rows}, reverse=True)
    methods = list(dict.fromkeys(r[2] for r in rows if r[3] is None))
    fig, axes = plt.subplots(1, len(snrs), figsize=(3 * len(snrs), 3.2), sharey=True)
    for ax, s in zip(np.atleast_1d(axes), snrs):
        data = [
            [r[4]["gospa"] for r in rows if r[1] == s and r[2] == m and r[3] is None]
            for m in methods
        ]
        ax.boxplot(data)
        ax.set_xticks(range(1, len(methods) + 1), methods, rotation=30)
        ax.set_title(f"{s:g} dB")
    np.atleast_1d(axes)[0].set_ylabel("mean GOSPA per sequence")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def trajectory(truth_pos, truth_ids, result, path: str, title: str) -> None:
    """Truth (thin, grey) and the tracks (one colour per identity)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(8, 4))
    cmap = plt.get_cmap("tab20")
    ids = sorted({int(i) for f in truth_ids for i in f})
    for k, tid in enumerate(ids):
        pts = np.array([p[list(i).index(tid)] for p, i in zip(truth_pos, truth_ids) if tid in i])
        axes[0].plot(pts[:, 0], pts[:, 1], "-", color=cmap(k % 20), lw=0.8)
    for k, (_lab, (_, pts)) in enumerate(sorted(result.tracks.items())):
        axes[1].plot(pts[:, 0], pts[:, 1], "-", color=cmap(k % 20), lw=0.8)
    for ax, t in zip(axes, ("truth", "track_multi")):
        ax.add_patch(plt.Circle((0, 0), 1.0, fill=False, color="k", lw=0.5))
        ax.set_aspect("equal")
        ax.set_xlim(-1.05, 1.05)
        ax.set_ylim(-1.05, 1.05)
        ax.set_title(t)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_csv(res, path: str) -> str:
    """One row per (cell, repetition), without the per-sequence seconds (they differ run to
    run)."""
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["rep", "snr", "method", "separation", *FIELDS])
        for rep, snr, m, d, met, _seconds in res.rows:
            w.writerow([rep, snr, m, "" if d is None else d, *[met[k] for k in FIELDS]])
    return path


def write_multi(res, out: str) -> list:
    paths = [write_csv(res, os.path.join(out, "results.csv"))]
    p = os.path.join(out, "summary.md")
    with open(p, "w") as fh:
        fh.write(summary(res))
    paths.append(p)
    p = os.path.join(out, "boxplots.png")
    boxplots(res.rows, p)
    paths.append(p)
    p = os.path.join(out, "trajectory.png")
    pos, ids, result, title = res.sample
    trajectory(pos, ids, result, p, title)
    paths.append(p)
    p = os.path.join(out, "config.json")
    meta = {
        "jac_peaks_params": {f"{s:g}": list(fl) for s, fl in res.jac_params.items()},
        "timings_s": res.timings,
        "tasks": dataclasses.asdict(res.tasks),
    }
    with open(p, "w") as fh:
        json.dump({**config_dict(res.config), "scenario": "multi", **meta}, fh, indent=2)
    paths.append(p)
    return paths
