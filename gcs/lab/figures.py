"""Figures (PNG, matplotlib Agg): trajectories, velocities, control surfaces."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def trajectories(traj, scenario, path: Path, title: str = "", b: int = 0, extra=None):
    fig, ax = plt.subplots(figsize=(9, 6))
    s = np.linspace(scenario.path.project(traj.x[0, b, 0], traj.y[0, b, 0]) - 200,
                    scenario.ref_s0() + scenario.v_d * traj.t[-1], 2000)
    px, py = scenario.path.point(s)
    ax.plot(px, py, "k--", lw=1, label="desired path")
    for i, name in enumerate(traj.names):
        ax.plot(traj.x[:, b, i], traj.y[:, b, i], lw=1.5, label=name)
        ax.plot(traj.x[0, b, i], traj.y[0, b, i], "o", color=ax.lines[-1].get_color())
    if extra:
        for label, (x, y, style) in extra.items():
            ax.plot(x, y, style, lw=1, label=label)
    # formation snapshots
    for k in np.linspace(0, len(traj.t) - 1, 6).astype(int):
        ax.plot(traj.x[k, b, :], traj.y[k, b, :], ":", color="grey", lw=0.8)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [units]")
    ax.set_ylabel("y [units]")
    ax.set_title(title or f"Tracking paths ({scenario.name})")
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def velocities(traj, path: Path, title: str = "", b: int = 0, v_d: float | None = None, planned=None):
    """``planned``: the speed plan's leader speed per step (T,), drawn dashed when given."""
    fig, ax = plt.subplots(figsize=(9, 4))
    for i, name in enumerate(traj.names):
        ax.plot(traj.t, traj.v[:, b, i], lw=1.2, label=name)
    if v_d is not None:
        ax.axhline(v_d, color="k", ls="--", lw=0.8, label="v_d")
    if planned is not None:
        ax.plot(traj.t, planned, color="k", ls="-.", lw=1.0, label="planned leader speed")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("forward speed [units/s]")
    ax.set_title(title or "Forward velocities")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _surface(X, Y, Z, xlabel, ylabel, zlabel, title, path):
    fig = plt.figure(figsize=(7, 5.5))
    ax = fig.add_subplot(111, projection="3d")
    ax.plot_surface(X, Y, Z, cmap="viridis", rstride=1, cstride=1, linewidth=0.1, antialiased=True)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_zlabel(zlabel)
    ax.set_title(title)
    ax.view_init(elev=28, azim=-130)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def control_surfaces(leader_rb, follower_rb, out: Path, n: int = 41):
    """Fig. 3 and Fig. 6a/6b, computed by scikit-fuzzy (the reference) from the rule files."""
    from gcs.control.skfuzzy_ref import make_simulation

    g = np.linspace(-1, 1, n)
    X, Y = np.meshgrid(g, g)
    sim = make_simulation(leader_rb)
    sim.input["angle_error"] = X.ravel()
    sim.input["change_of_error"] = Y.ravel()
    sim.compute()
    _surface(X, Y, sim.output["actuator_angle"].reshape(X.shape), "angle error", "change of error",
             "actuator angle", "Leader controller surface (Table I)", out / "surface_leader.png")
    sim = make_simulation(follower_rb)
    sim.input["Ex2"] = X.ravel()
    sim.input["Ey2"] = Y.ravel()
    sim.input["theta_e2"] = np.zeros(X.size)
    sim.compute()
    _surface(X, Y, sim.output["delta2"].reshape(X.shape), "Ex2", "Ey2", "delta2",
             "Follower: actuator orientation delta2 (theta_e2 = 0)", out / "surface_follower_delta.png")
    _surface(X, Y, sim.output["v2"].reshape(X.shape), "Ex2", "Ey2", "v2",
             "Follower: forward velocity v2 (theta_e2 = 0)", out / "surface_follower_speed.png")
