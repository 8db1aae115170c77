"""Timing baseline for bench/tuning.py only: the fused GA kernel as it was before the one formation step.

This is a frozen copy of gcs/tuning/kernel.py (later gcs/lab/kernel.py), deleted from the
package by issue 8 ("one formation step"): the GA now runs gcs.lab.closedloop.run with
gcs.control.formation.FuzzyFormationController, whose one step took over the kernel's
tricks (references precomputed, the odd-part table, gains sliced once). It is kept here
so that bench/tuning.py can time the one step against the kernel in the same run (the
machine is shared, so seconds from another run are not comparable). It is not part of
gcs, nothing imports it but the bench, and it is not kept in step with the controller:
if the controller's behaviour changes, only its agreement check in the bench moves.

What it computes, step for step: leader eq. 2-5, follower eq. 7-9 with feed-forward and
the rejoin supervisor, the actuator limits, then the vehicle limits and the unicycle step
of sim.kinematics, with the reference points of every step computed before the loop, the
follower's odd part read from G = (T - T mirrored) / 2 and no per-step dataclasses.
"""

from __future__ import annotations

import numpy as np

from gcs.control.angles import wrap_angle
from gcs.control.fuzzy import SurfaceTable
from gcs.control.gains import GAIN_NAMES
from sim.kinematics import unicycle_step


class _Table:
    """Multilinear interpolation on a regular [-1, 1]^d grid, several outputs at once."""

    def __init__(self, tables: list[np.ndarray]):
        self.points = tables[0].shape[0]
        self.d = tables[0].ndim
        self.step = 2.0 / (self.points - 1)
        self.flat = [t.ravel() for t in tables]
        self.strides = [self.points ** (self.d - 1 - i) for i in range(self.d)]

    def __call__(self, *xs):
        u = (np.minimum(np.maximum(np.stack(xs), -1.0), 1.0) + 1.0) / self.step  # (d, N), all axes at once
        i = np.minimum(u.astype(np.intp), self.points - 2)
        fr = u - i
        lo_all = 1.0 - fr
        base = i[-1]  # stride 1
        for a in range(self.d - 1):
            base = base + i[a] * self.strides[a]
        corners = [(1.0, 0)]
        for a, s in enumerate(self.strides):
            f, lo = fr[a], lo_all[a]
            corners = [(w * lo, o) for w, o in corners] + [(w * f, o + s) for w, o in corners]
        gather = [base + o for _, o in corners]
        out = []
        for flat in self.flat:
            acc = 0.0
            for (w, _), g in zip(corners, gather):
                acc = acc + w * flat[g]
            out.append(acc)
        return out


class FusedKernel:
    """Built once from a FuzzyFormationController (its rule bases, formation, rejoin).
    Its ``run`` is one ~110-line loop, as it was; frozen, so not split."""

    def __init__(self, controller, leader_points: int = 361, follower_points: int = 61):
        c = controller
        self.formation = c.formation
        self.rejoin = c.rejoin
        # The same table sizes as FuzzyFormationController(surface=True).
        lt = SurfaceTable(c.leader_engine, leader_points)
        ft = SurfaceTable(c.follower_engine, follower_points)
        self.leader = _Table([lt.tables["actuator_angle"]])
        flip = (slice(None, None, -1),) * 3
        self.follower = _Table([0.5 * (ft.tables[k] - ft.tables[k][flip]) for k in ("delta2", "v2")])

    def run(self, sc, gains_rows: np.ndarray, start, duration_s: float, lim):
        """Simulate B formations; gains_rows (B, 10) in GAIN_NAMES order; start = (x, y, th) (B, R).
        Returns (t, x, y, th) with x etc. of shape (T, B, R)."""
        f, act, rj = self.formation, self.formation.actuator, self.rejoin
        g = {k: gains_rows[:, i : i + 1].copy() for i, k in enumerate(GAIN_NAMES)}
        K_e, K_de, K_Ex, K_dEx, K_Ey, K_dEy = (g[k] for k in GAIN_NAMES[:6])
        K_v, K_dv, K_delta, K_ddelta = (g[k] for k in GAIN_NAMES[6:])
        dt = sc.dt_s
        n = int(round(duration_s / dt))
        x, y, th = (np.array(a, dtype=float) for a in start)
        b, r = x.shape
        Dx, Dy = f.offsets_x[None, 1:], f.offsets_y[None, 1:]
        v_d = f.v_d
        s0 = sc.path.project(x[:, 0], y[:, 0]) + sc.ref_lead
        tk = np.arange(n + 1)[:, None] * dt
        s_ref = s0[None, :] + sc.v_d * tk
        RX, RY = sc.path.point(s_ref)
        KAP = sc.path.curvature(s_ref)
        curved = bool(np.any(KAP))
        FFD = np.arctan(act.wheelbase * KAP)
        X = np.empty((n + 1, b, r))
        Y = np.empty_like(X)
        TH = np.empty_like(X)
        v_prev = np.zeros((b, r))
        dv_act = act.max_accel * dt
        dv_lim = lim.max_accel * dt
        ms, L = act.max_steer_rad, act.wheelbase
        v1 = np.full((b, 1), v_d)
        prev_e = prev_u = prev_ex = prev_ey = prev_ud = prev_uv = None
        rejoining = np.zeros((b, r - 1), dtype=bool)
        for k in range(n + 1):
            X[k], Y[k], TH[k] = x, y, th
            x1, y1, th1 = x[:, :1], y[:, :1], th[:, :1]
            # ---- leader (gcs.control.leader.leader_step)
            rx, ry, kap = RX[k][:, None], RY[k][:, None], KAP[k][:, None]
            ex1, ey1 = rx - x1, ry - y1
            theta_d = np.arctan2(ey1, ex1)
            if curved:
                theta_d = theta_d - np.arcsin(np.clip(kap * np.hypot(ex1, ey1) / 2.0, -1.0, 1.0))
            e = wrap_angle(theta_d - th1)
            de = wrap_angle(e - prev_e) if k else np.zeros_like(e)
            (u,) = self.leader(K_e * e, K_de * de)
            du = u - prev_u if k else np.zeros_like(u)
            delta1 = K_delta * u + K_ddelta * du + FFD[k][:, None]
            prev_e, prev_u = e, u
            w1 = v1 * np.tan(np.clip(delta1, -ms, ms)) / L
            vp1 = v_prev[:, :1]
            v1c = np.clip(np.clip(v1, act.min_speed, act.max_speed), vp1 - dv_act, vp1 + dv_act)
            w1c = np.clip(w1, -act.max_turn_rate, act.max_turn_rate)
            # ---- followers (gcs.control.follower.follower_step)
            c, s = np.cos(th1), np.sin(th1)
            rxw, ryw = x[:, 1:] - x1, y[:, 1:] - y1
            ex = rxw * c + ryw * s - Dx
            ey = -rxw * s + ryw * c - Dy
            vx = v1c - w1c * Dy
            vy = w1c * Dx
            v_ff = np.hypot(vx, vy)
            th_ref = th1 + np.arctan2(vy, vx)
            th2 = th[:, 1:]
            the = wrap_angle(th_ref - th2)
            if k:
                in_x = K_Ex * ex + K_dEx * (ex - prev_ex)
                in_y = K_Ey * ey + K_dEy * (ey - prev_ey)
            else:
                in_x = K_Ex * ex + K_dEx * 0.0
                in_y = K_Ey * ey + K_dEy * 0.0
            u_d, u_v = self.follower(in_x, in_y, K_e * the)
            if k:
                delta2 = K_delta * u_d + K_ddelta * (u_d - prev_ud)
                v2 = v_ff + v_d * (K_v * u_v + K_dv * (u_v - prev_uv))
            else:
                delta2 = K_delta * u_d + K_ddelta * 0.0
                v2 = v_ff + v_d * (K_v * u_v + K_dv * 0.0)
            prev_ex, prev_ey, prev_ud, prev_uv = ex, ey, u_d, u_v
            w2 = np.broadcast_to(w1c, ex.shape)
            if rj is not None:
                wx, wy = -(ex * c - ey * s), -(ex * s + ey * c)
                d = np.hypot(wx, wy)
                pull = v_d * np.minimum(d / rj.radius_in, 1.0) / np.maximum(d, 1e-9)
                ax = v_ff * np.cos(th_ref) + pull * wx
                ay = v_ff * np.sin(th_ref) + pull * wy
                herr = wrap_angle(np.arctan2(ay, ax) - th2)
                ath = np.abs(the)
                enter = (d > rj.radius_out) | (ath > rj.heading_out_rad)
                leave = (d < rj.radius_in) & (ath < rj.heading_in_rad)
                rejoining = np.where(rejoining, ~leave, enter)
                v_rj = np.hypot(ax, ay) * np.maximum(np.cos(herr), 0.1)
                v2 = np.where(rejoining, v_rj, v2)
                delta2 = np.where(rejoining, 0.0, delta2)
                w2 = np.where(rejoining, w2 + rj.heading_gain * herr, w2)
            # ---- actuator (gcs.control.formation / actuator)
            w2 = w2 + np.clip(v2, act.min_speed, act.max_speed) * np.tan(np.clip(delta2, -ms, ms)) / L
            vp2 = v_prev[:, 1:]
            v2 = np.clip(np.clip(v2, act.min_speed, act.max_speed), vp2 - dv_act, vp2 + dv_act)
            w2 = np.clip(w2, -act.max_turn_rate, act.max_turn_rate)
            v = np.concatenate([v1c, v2], axis=1)
            w = np.concatenate([w1c, w2], axis=1)
            # ---- vehicle limits and plant (gcs.lab.closedloop.run)
            v = np.clip(np.clip(v, v_prev - dv_lim, v_prev + dv_lim), lim.min_speed, lim.max_speed)
            w = np.clip(w, -lim.max_turn_rate, lim.max_turn_rate)
            if k < n:
                x, y, th = unicycle_step(x, y, th, v, w, dt)
                v_prev = v
        return np.arange(n + 1) * dt, X, Y, TH
