"""The ten scaling factors of the paper's Table III and where each one enters.

Roles (the paper names the factors but not the structure; ours is "PD-like":
each factor K_x scales a signal and its partner K_dx scales the signal's
change over one control step, Delta x(k) = x(k) - x(k-1), as in eq. 4):

Leader (gcs/control/leader.py), eq. 2-5:
    K_e       angle error theta_e1 [rad] -> fuzzy input "angle_error"
    K_de      change of error d theta_e1 per step [rad] -> "change_of_error"
    K_delta   fuzzy output u1 -> actuator angle:  delta_1 = K_delta*u1 + K_ddelta*Delta u1
    K_ddelta  change of the fuzzy output per step (shared with the follower's delta_2)
Follower (gcs/control/follower.py), eq. 7-9:
    K_Ex, K_dEx   Ex2 [units] -> input "Ex2" = K_Ex*Ex2 + K_dEx*Delta Ex2
    K_Ey, K_dEy   Ey2 [units] -> input "Ey2" = K_Ey*Ey2 + K_dEy*Delta Ey2
    K_e           theta_e2 [rad] -> input "theta_e2" = K_e*theta_e2 (the paper lists
                  no separate heading factor for the follower; it shares the leader's)
    K_delta, K_ddelta   u_delta -> delta_2 = K_delta*u_d + K_ddelta*Delta u_d
    K_v, K_dv     u_v -> speed correction: v_2 = v_ff + v_d*(K_v*u_v + K_dv*Delta u_v)
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, make_dataclass
from pathlib import Path

import numpy as np

from fleetbase.config import InvalidConfigError, load_table, read_toml, setting

GAIN_NAMES = ("K_e", "K_de", "K_Ex", "K_dEx", "K_Ey", "K_dEy", "K_v", "K_dv", "K_delta", "K_ddelta")

#: Documented search bounds (also enforced when a gains file is loaded).
GAIN_BOUNDS: dict[str, tuple[float, float]] = {
    "K_e": (0.0, 2.0),
    "K_de": (0.0, 1.0),
    "K_Ex": (0.0, 0.05),
    "K_dEx": (0.0, 0.05),
    "K_Ey": (0.0, 0.05),
    "K_dEy": (0.0, 0.05),
    "K_v": (0.0, 10.0),
    "K_dv": (0.0, 1.0),
    "K_delta": (0.0, 1.0),
    "K_ddelta": (0.0, 1.0),
}


class GainsError(InvalidConfigError):
    """A gains file or gains value is invalid; the message names what and where."""


#: The [gains] table: every factor required, within GAIN_BOUNDS.
GainsTable = make_dataclass("GainsTable", [(k, float, setting(ge=lo, le=hi)) for k, (lo, hi) in GAIN_BOUNDS.items()],
                            frozen=True)


@dataclass(frozen=True)
class GainsFile:
    """A gains file: [gains] and an optional free-form [meta] (criterion, seed, ... of a GA run)."""

    gains: GainsTable
    meta: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Gains:
    """Scaling factors; each may be a float or an array broadcastable over rovers."""

    K_e: float | np.ndarray
    K_de: float | np.ndarray
    K_Ex: float | np.ndarray
    K_dEx: float | np.ndarray
    K_Ey: float | np.ndarray
    K_dEy: float | np.ndarray
    K_v: float | np.ndarray
    K_dv: float | np.ndarray
    K_delta: float | np.ndarray
    K_ddelta: float | np.ndarray

    def as_dict(self) -> dict:
        return {k: (float(v) if np.ndim(v) == 0 else np.asarray(v).tolist()) for k, v in asdict(self).items()}

    def as_vector(self) -> np.ndarray:
        return np.array([float(getattr(self, k)) for k in GAIN_NAMES])

    @classmethod
    def from_vector(cls, vec) -> "Gains":
        vec = np.asarray(vec, dtype=float)
        return cls(**{k: vec[..., i] for i, k in enumerate(GAIN_NAMES)})

    def broadcast(self, shape) -> "Gains":
        return Gains(**{f.name: np.broadcast_to(np.asarray(getattr(self, f.name), float), shape) for f in fields(self)})


#: Table III of the paper, columns 30 / 50 / 80 generations.
TABLE_III = {
    30: Gains(0.2915, 0.0012, 0.0025, 0.0001, 0.0021, 0.0001, 3.8266, 0.0017, 0.3911, 0.0029),
    50: Gains(0.3145, 0.0015, 0.0019, 0.0001, 0.0022, 0.0001, 4.1235, 0.00021, 0.3805, 0.0021),
    80: Gains(0.3182, 0.0009, 0.0027, 0.0001, 0.0021, 0.0001, 4.9512, 0.0023, 0.4479, 0.0031),
}
DEFAULT_GAINS = TABLE_III[50]


def validate(values: dict, source: str = "<gains>") -> Gains:
    """The ten gains of a [gains] table (all required, within GAIN_BOUNDS); GainsError names source and gain."""
    t = load_table(GainsTable, values, where=source, section="gains", error=GainsError)
    return Gains(**{k: getattr(t, k) for k in GAIN_NAMES})


def load_gains(path: str | Path) -> Gains:
    path = Path(path)
    data = read_toml(path, error=GainsError, what="gains file")
    f = load_table(GainsFile, data, where=str(path), error=GainsError)
    return Gains(**{k: getattr(f.gains, k) for k in GAIN_NAMES})


def dump_gains(g: Gains, meta: dict | None = None) -> str:
    lines = []
    if meta:
        lines.append("[meta]")
        for k, v in meta.items():
            lines.append(f"{k} = {v!r}" if not isinstance(v, str) else f'{k} = "{v}"')
        lines.append("")
    lines.append("[gains]")
    for k in GAIN_NAMES:
        lines.append(f"{k} = {float(getattr(g, k))!r}")
    return "\n".join(lines) + "\n"
