"""Outputs of a tuning run: convergence figure (like the paper's Fig. 8) and a
Table III-like table (Markdown and JSON). Pure functions of the results plus
the file they write."""

from __future__ import annotations

import json
from pathlib import Path

from gcs.control.gains import GAIN_NAMES, TABLE_III, Gains


def convergence_figure(history_J: list[float], path: Path, criterion: str, marks=(), title: str | None = None,
                       reference: tuple[str, float] | None = None):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    gens = list(range(len(history_J)))
    ax.plot(gens, history_J, "-o", ms=3, lw=1.5, label="best J so far")
    if reference is not None:
        ax.axhline(reference[1], color="C3", ls=":", lw=1.2, label=f"{reference[0]}: J = {reference[1]:.4g}")
    for g in sorted(marks):
        if g < len(history_J):
            ax.axvline(g, color="0.6", ls="--", lw=0.8)
            ax.annotate(f"{g} gen.", (g, history_J[g]), textcoords="offset points", xytext=(4, 8), fontsize=8)
    ax.set_xlabel("generation")
    ax.set_ylabel(f"best {criterion.upper()} criterion J (lower is better)")
    ax.set_title(title or f"GA progress: best {criterion.upper()} per generation")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="center right")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def table(columns: dict[int, tuple[Gains, float]], criterion: str, paper_J: dict[int, float] | None = None) -> dict:
    """Factors and training criterion for each generation count (ours), with the
    paper's Table III columns (and their criterion on the same cases) beside them."""
    out = {"criterion": criterion, "ours": {}, "paper": {}}
    for g, (gains, j) in sorted(columns.items()):
        out["ours"][str(g)] = {"gains": {k: float(getattr(gains, k)) for k in GAIN_NAMES}, "J": float(j)}
    for g, gains in TABLE_III.items():
        out["paper"][str(g)] = {"gains": {k: float(getattr(gains, k)) for k in GAIN_NAMES},
                                "J": None if paper_J is None else float(paper_J[g])}
    return out


def table_markdown(t: dict) -> str:
    ours = list(t["ours"])
    paper = list(t["paper"])
    head = ["factor"] + [f"ours, {g} gen." for g in ours] + [f"paper, {g} gen." for g in paper]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for k in GAIN_NAMES:
        row = [k] + [f"{t['ours'][g]['gains'][k]:.4g}" for g in ours] + [f"{t['paper'][g]['gains'][k]:.4g}" for g in paper]
        lines.append("| " + " | ".join(row) + " |")
    crit = t["criterion"].upper()
    row = [f"J ({crit}, training cases)"] + [f"{t['ours'][g]['J']:.4g}" for g in ours] + [
        "-" if t["paper"][g]["J"] is None else f"{t['paper'][g]['J']:.4g}" for g in paper]
    lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def write_table(t: dict, md_path: Path, json_path: Path):
    md_path.write_text(table_markdown(t))
    json_path.write_text(json.dumps(t, indent=2) + "\n")
