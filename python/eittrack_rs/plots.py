"""Figures: the paper's Fig. 3 (boxplots per SNR) and Fig. 4 (mean error vs SNR), and a
trajectory drawn on the mesh.

Figures are made with ``matplotlib.figure.Figure`` and saved directly: no pyplot state and no
backend switch, so importing this module leaves a notebook's backend alone.
"""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure


def _subplots(ncols: int = 1, figsize=(5, 3.6)):
    fig = Figure(figsize=figsize)
    return fig, fig.subplots(1, ncols, squeeze=False)


def _labels(res):
    return [(m, v) for v in res.params for m in res.config.methods]


def boxplots(res, path: str) -> str:
    snrs = res.config.snrs
    fig, axes = _subplots(len(snrs), (3.2 * len(snrs), 3.6))
    for ax, s in zip(axes[0], snrs):
        keys = _labels(res)
        ax.boxplot([res.mae(m, s, v) for m, v in keys], showfliers=True)
        ax.set_xticks(range(1, len(keys) + 1))
        ax.set_xticklabels(
            [m if v == "paper" else f"{m}\n({v})" for m, v in keys], rotation=45, fontsize=7
        )
        ax.set_title(f"SNR {s:g} dB")
        ax.set_ylabel("mean error per repetition")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def mae_vs_snr(res, path: str) -> str:
    snrs = np.array(res.config.snrs, dtype=float)
    fig, axes = _subplots()
    ax = axes[0][0]
    for m, v in _labels(res):
        means = [res.mae(m, s, v).mean() for s in res.config.snrs]
        ax.plot(snrs, means, marker="o", ls="-" if v == "paper" else "--", label=f"{m} ({v})")
    ax.axhline(res.floor, color="grey", lw=0.8, ls=":", label="nearest-centroid floor")
    ax.set_xlabel("SNR (dB)")
    ax.set_ylabel("mean absolute error")
    ax.invert_xaxis()
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def draw_mesh(ax, mesh):
    nodes, tri = mesh.nodes, mesh.elements
    ax.triplot(nodes[:, 0], nodes[:, 1], tri, color="0.85", lw=0.5)
    el = np.array([nodes[e].mean(axis=0) for e in mesh.electrodes])
    ax.plot(el[:, 0], el[:, 1], "ks", ms=3)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])


def trajectory(res, path: str, snr=None, n_frames: int = 60) -> str:
    """Repetition 0: the true path and each method's estimate, over its first frames."""
    s = res.config.snrs[len(res.config.snrs) // 2] if snr is None else snr
    variant = "tuned" if "tuned" in res.params else "paper"
    methods = res.config.methods
    fig, axes = _subplots(len(methods), (3.3 * len(methods), 3.5))
    truth = res.sample["truth"][:n_frames]
    for ax, m in zip(axes[0], methods):
        draw_mesh(ax, res.meshes[1])
        est = res.sample[(m, s, variant)][:n_frames]
        ax.plot(truth[:, 0], truth[:, 1], "-", color="tab:green", lw=1.2, label="true")
        ax.plot(est[:, 0], est[:, 1], ".-", color="tab:red", lw=0.8, ms=3, label="estimate")
        ax.set_title(f"{m}, {s:g} dB ({variant})", fontsize=9)
    axes[0][0].legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def track_figure(mesh, centers, path: str, title: str = "", others=None) -> str:
    """A tracked trajectory (T, 2) on the mesh, coloured by time; ``others`` adds named ones."""
    series = {"estimate": centers} if others is None else dict(others)
    fig, axes = _subplots(len(series), (4 * len(series), 4))
    for ax, (name, c) in zip(axes[0], series.items()):
        draw_mesh(ax, mesh)
        ax.plot(c[:, 0], c[:, 1], "-", color="0.5", lw=0.6)
        sc = ax.scatter(c[:, 0], c[:, 1], c=np.arange(len(c)), cmap="viridis", s=12, zorder=3)
        ax.set_title(f"{title} {name}".strip(), fontsize=9)
    fig.colorbar(sc, ax=axes[0].tolist(), label="frame", shrink=0.8)
    fig.savefig(path, dpi=110)
    return path


def animation_frames(n_frames: int, max_frames: int) -> np.ndarray:
    """The frames an animation shows: all of them up to ``max_frames``, else ``max_frames``
    evenly spaced ones, the first and last included."""
    if n_frames <= max_frames:
        return np.arange(n_frames)
    return np.unique(np.round(np.linspace(0, n_frames - 1, max_frames)).astype(np.int64))


def track_animation(mesh, centers, spread, path: str, max_frames: int = 120, fps: int = 10) -> str:
    """A GIF of the estimate moving over the mesh, with a circle of radius ``spread`` (the
    posterior std of the position; not drawn where it is NaN) and the path so far.

    Long sequences are subsampled by :func:`animation_frames` so that the file stays small;
    each image's title gives the frame it shows.
    """
    from matplotlib.animation import FuncAnimation, PillowWriter
    from matplotlib.patches import Circle

    c = np.asarray(centers, dtype=float)
    s = np.asarray(spread, dtype=float)
    shown = animation_frames(len(c), max_frames)
    fig, axes = _subplots(figsize=(4, 4))
    ax = axes[0][0]
    draw_mesh(ax, mesh)
    (trail,) = ax.plot([], [], "-", color="0.5", lw=0.6)
    (dot,) = ax.plot([], [], "o", color="tab:red", ms=3, zorder=4)
    ring = Circle((0.0, 0.0), 0.0, fill=False, color="tab:red", lw=1.2, zorder=4)
    ax.add_patch(ring)
    title = ax.set_title("", fontsize=9)

    def draw(k):
        t = shown[k]
        trail.set_data(c[: t + 1, 0], c[: t + 1, 1])
        dot.set_data([c[t, 0]], [c[t, 1]])
        ring.set_center((c[t, 0], c[t, 1]))
        ring.set_radius(s[t] if np.isfinite(s[t]) else 0.0)
        ring.set_visible(bool(np.isfinite(s[t])))
        spread_text = f", spread {s[t]:.3f}" if np.isfinite(s[t]) else ""
        title.set_text(f"frame {t} of {len(c)}{spread_text}")
        return trail, dot, ring, title

    anim = FuncAnimation(fig, draw, frames=len(shown), blit=False)
    anim.save(path, writer=PillowWriter(fps=fps), dpi=80)
    return path


def tracks_figure(mesh, tracks: dict, path: str, title: str = "") -> str:
    """Several tracks ``{name: (n, 2) positions}`` on the mesh in one panel, one colour each."""
    fig, axes = _subplots(figsize=(4.6, 4))
    ax = axes[0][0]
    draw_mesh(ax, mesh)
    for name, c in tracks.items():
        ax.plot(c[:, 0], c[:, 1], ".-", lw=0.6, ms=3, label=name)
    if tracks:
        ax.legend(fontsize=7, loc="lower left")
    ax.set_title(title, fontsize=9)
    fig.savefig(path, dpi=110)
    return path
