"""Figures of an exploration run: the map with trajectories (as the paper's Fig. 9) and coverage over time.

matplotlib object API only (Figure + Agg canvas), no pyplot, no global backend.
"""

from __future__ import annotations

import io

import numpy as np

__all__ = ["map_tracks_png", "coverage_png"]

_COLORS = ["#ffffff", "#cfead2", "#5a4632", "#e0201b"]
_ROVER = ["#1f5fd0", "#e08a00", "#7a2fb8", "#118a8a", "#c03070"]


def _canvas(w_in, h_in, dpi):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w_in, h_in), dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def map_tracks_png(rock, mine, swept, track, *, cell_size_m=1.0, names=(), paths=(), truth=None,
                   title=None, dpi=90, size_in=6.5) -> bytes:
    """Map layers (swept green, rocks brown, mines red) + rover tracks (T, R, 2) + desired paths.

    truth: optional (circles (C, 3), polygons, mines (M, 2)) drawn as outlines / crosses to compare.
    """
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Circle, Patch, Polygon

    cls = np.zeros(rock.shape, dtype=np.uint8)
    cls[swept.astype(bool)] = 1
    cls[rock.astype(bool)] = 2
    cls[mine.astype(bool)] = 3
    n_r, n_c = rock.shape
    fig = _canvas(size_in, size_in, dpi)
    ax = fig.add_subplot(1, 1, 1)
    ax.imshow(cls, origin="lower", cmap=ListedColormap(_COLORS), vmin=0, vmax=3, interpolation="nearest",
              extent=(0, n_c * cell_size_m, 0, n_r * cell_size_m))
    if truth is not None:
        circles, polys, mines = truth
        for cx, cy, r in circles:
            ax.add_patch(Circle((cx, cy), r, fill=False, ec="#333333", lw=0.6, ls="--"))
        for p in polys:
            ax.add_patch(Polygon(p, closed=True, fill=False, ec="#333333", lw=0.6, ls="--"))
        if len(mines):
            ax.plot(mines[:, 0], mines[:, 1], "x", color="#900000", ms=4, mew=0.8, label="mine (truth)")
    for p in paths:
        ax.plot(p[:, 0], p[:, 1], ":", color="#555555", lw=0.8)
    tr = np.asarray(track)
    for r in range(tr.shape[1]):
        lab = names[r] if r < len(names) else f"rover {r}"
        ax.plot(tr[:, r, 0], tr[:, r, 1], "-", color=_ROVER[r % len(_ROVER)], lw=1.0, label=lab)
        ax.plot(tr[-1, r, 0], tr[-1, r, 1], "o", color=_ROVER[r % len(_ROVER)], ms=4)
    h, _ = ax.get_legend_handles_labels()
    h += [Patch(facecolor=_COLORS[1], label=f"swept ({int(swept.sum())})"),
          Patch(facecolor=_COLORS[2], label=f"rock cells ({int(rock.sum())})"),
          Patch(facecolor=_COLORS[3], label=f"mine cells ({int(mine.sum())})")]
    ax.legend(handles=h, loc="upper right", fontsize=7, framealpha=0.85)
    ax.set_xlim(0, n_c * cell_size_m)
    ax.set_ylim(0, n_r * cell_size_m)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    if title:
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    return _png(fig)


def coverage_png(t_s, coverage, *, target=None, t_target_s=None, title=None, dpi=90) -> bytes:
    fig = _canvas(6.0, 3.2, dpi)
    ax = fig.add_subplot(1, 1, 1)
    ax.plot(np.asarray(t_s), 100 * np.asarray(coverage), "-", color="#1f5fd0", lw=1.2, label="swept share of AoI")
    if target is not None:
        ax.axhline(100 * target, color="#888888", ls="--", lw=0.8, label=f"target {100 * target:.0f} %")
    if t_target_s is not None and np.isfinite(t_target_s):
        ax.axvline(t_target_s, color="#e0201b", ls=":", lw=0.8, label=f"reached at {t_target_s:.0f} s")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("coverage [%]")
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    if title:
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    return _png(fig)
