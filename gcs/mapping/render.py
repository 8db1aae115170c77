"""Pure renderers of a map: CSV text (the paper's 0/1 layout) and PNG bytes.

No files here; :mod:`gcs.mapping.store` writes the results atomically.
The PNG uses matplotlib's object API (``Figure`` + Agg canvas), so importing
this module does not touch pyplot or the process-wide backend.
"""

from __future__ import annotations

import io

import numpy as np

__all__ = ["to_csv", "from_csv", "render_png"]

# cell classes drawn in the PNG (later wins): free, swept, rock, mine
_COLORS = ["#ffffff", "#9fd8a4", "#5a4632", "#e0201b"]


def to_csv(T: np.ndarray) -> str:
    """The matrix as 0/1 comma-separated rows, row 0 (southmost, y = origin) first.

    This is the array order of T (``T[row, col]``), so ``from_csv(to_csv(T)) == T``.
    """
    T = np.asarray(T)
    if T.ndim != 2:
        raise ValueError(f"to_csv: T must be 2-D, got shape {T.shape}")
    return "\n".join(",".join("1" if v else "0" for v in row) for row in T) + "\n"


def from_csv(text: str) -> np.ndarray:
    rows = [line.split(",") for line in text.strip().splitlines()]
    if not rows or any(len(r) != len(rows[0]) for r in rows):
        raise ValueError("from_csv: ragged or empty CSV")
    a = np.array(rows)
    if not np.all((a == "0") | (a == "1")):
        raise ValueError("from_csv: cells must be 0 or 1")
    return (a == "1").astype(np.uint8)


def render_png(rock: np.ndarray, mine: np.ndarray, swept: np.ndarray, *, cell_size_m: float = 1.0,
               origin=(0.0, 0.0), rover_xy: np.ndarray | None = None, title: str | None = None,
               dpi: int = 100, size_in: float = 6.0) -> bytes:
    """PNG of the layers: swept light green, rocks brown, mines red; rovers as blue dots.

    North is up (row 0 at the bottom), axes in metres.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.colors import ListedColormap
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    cls = np.zeros(rock.shape, dtype=np.uint8)
    cls[swept.astype(bool)] = 1
    cls[rock.astype(bool)] = 2
    cls[mine.astype(bool)] = 3
    n_r, n_c = rock.shape
    ox, oy = origin
    fig = Figure(figsize=(size_in, size_in), dpi=dpi)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    ax.imshow(cls, origin="lower", cmap=ListedColormap(_COLORS), vmin=0, vmax=3, interpolation="nearest",
              extent=(ox, ox + n_c * cell_size_m, oy, oy + n_r * cell_size_m))
    if rover_xy is not None and len(rover_xy):
        rxy = np.asarray(rover_xy, dtype=float).reshape(-1, 2)
        ax.plot(rxy[:, 0], rxy[:, 1], "o", color="#1f5fd0", ms=5, label="rover")
    handles = [Patch(facecolor=_COLORS[1], label=f"swept ({int(swept.sum())})"),
               Patch(facecolor=_COLORS[2], label=f"rock ({int(rock.sum())})"),
               Patch(facecolor=_COLORS[3], label=f"mine ({int(mine.sum())})")]
    ax.legend(handles=handles, loc="upper right", fontsize=8, framealpha=0.9)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    if title:
        ax.set_title(title)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()
