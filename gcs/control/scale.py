"""The formation's own length scale: what makes one gains file work at every size (pure).

The Table III gains act on errors in world units (K_Ey = 0.0022 per unit): tuned for the paper's
formation, whose nearest slot is hypot(500, 300) = 583.1 units from the leader. A 7 m formation of
small rovers then sees a 4 m lateral error as an input of 0.009 and barely reacts (issue 9).

The controller therefore reads every length relative to the formation's own length scale L
(world units): errors enter the fuzzy inputs as ``e * PAPER_LENGTH_SCALE / L``, and the length
defaults (``ref_lead``, the rejoin radii, the baseline's minimum look-ahead) are the paper's
values times ``L / PAPER_LENGTH_SCALE``. At the paper's scale the ratio is exactly 1 and every
number is what it was before the normalisation (Table III stays reproducible).

L defaults to the distance of the nearest slot from the leader (the formation's spacing: the
paper's formation, its four-follower extension and a column all give their first rank), and can
be set in a scenario as ``[scenario] length_scale`` (units). Times need no separate scale: the
heading input is an angle, the speed correction is a fraction of v_d and the steering output an
angle, so what remains is the vehicle's own dynamics (docs/scale-invariance.md).

The vehicle's dynamics: against a plant whose speed and turn rate lag the setpoints (ArduPilot's
loops: ~0.5 s time constant, 0.1-0.2 s delay) a law with little lateral damping weaves (issue 9:
a ~12 s period). ``[scenario] damping_horizon_s`` (s, default 0: the terms as printed) makes the
follower's lateral derivative term look that far ahead: K_dEy * (Ey(k) - Ey(k-1)) * (1 + horizon / dt).
``along_damping_horizon_s`` does the same for the along-track K_dEx term: against ArduPilot's speed loop
(sim/plant.py) the along-track error limit-cycles without it (docs/scale-invariance.md, "Against the
firmware-like plant"). Keep it short (0.3 s): a long one makes the discrete derivative chatter on a
plant without lag.
"""

from __future__ import annotations

import math

import numpy as np

#: The paper's length scale: its slots (-500, -300) and (-500, 300), world units.
PAPER_LENGTH_SCALE = math.hypot(500.0, 300.0)

#: The paper's ref_lead (units), the default scaled by :func:`length_ratio`.
PAPER_REF_LEAD = 150.0


def formation_length_scale(offsets_x, offsets_y):
    """The distance of the nearest slot from the leader (units); the paper's scale without followers.

    ``offsets_x``, ``offsets_y``: the robots' slots, robot 0 (the leader, at (0, 0)) first: (R,) gives
    a float; (B, R), one formation per batch row (the GA's batches), gives a (B, 1) column."""
    ox, oy = np.asarray(offsets_x, dtype=float), np.asarray(offsets_y, dtype=float)
    if ox.ndim == 2:
        d = np.hypot(ox[:, 1:], oy[:, 1:])
        m = np.where(d > 0, d, np.inf).min(axis=1, initial=np.inf, keepdims=True)
        return np.where(np.isfinite(m), m, PAPER_LENGTH_SCALE)
    d = np.hypot(ox[1:], oy[1:])
    d = d[d > 0]
    return float(d.min()) if d.size else PAPER_LENGTH_SCALE


def length_ratio(length_scale):
    """L / PAPER_LENGTH_SCALE: 1.0 exactly at the paper's scale (element-wise for an array of scales)."""
    if np.ndim(length_scale):
        ls = np.asarray(length_scale, dtype=float)
        if not np.all((ls > 0) & np.isfinite(ls)):
            raise ValueError(f"length_scale must be positive finite lengths, got {ls!r}")
        return np.where(ls == PAPER_LENGTH_SCALE, 1.0, ls / PAPER_LENGTH_SCALE)
    if not (length_scale > 0 and math.isfinite(length_scale)):
        raise ValueError(f"length_scale must be a positive finite length, got {length_scale!r}")
    return 1.0 if length_scale == PAPER_LENGTH_SCALE else float(length_scale) / PAPER_LENGTH_SCALE
