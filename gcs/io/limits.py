"""The [limits] section of a fleet config: what bounds `gcs run`'s memory and disk, and how its
fault boundary retries (gcs.io.guard). Every value has a default; an unattended run stays bounded
without the section.

    [limits]
    recording_mib = 64.0       # the mission recording ring (metrics / figures at the end cover its window)
    tlog_segment_mib = 64.0    # the .tlog rotates at this size ...
    tlog_total_mib = 1024.0    # ... and its rotated segments together stay under this (oldest deleted)
    inbox_max = 65536          # items waiting in the service inbox (direct links, presence); more: dropped, counted
    map_queries_max = 64       # map snapshot queries waiting; more: dropped (the querier times out), counted
    retry_min_s = 1.0          # a failed optional part (map save / publish, tlog, status) is retried after this,
    retry_max_s = 30.0         # doubling up to this (wall-clock seconds)
    hold_confirm_s = 2.0       # at shutdown, after HOLD: wait this long at most for the rovers' heartbeats to show it
    stop_grace_s = 8.0         # after SIGINT / SIGTERM: a process still running this long logs its stacks, exits 3
    stats_samples = 20000      # per-tick loop timings kept for --stats (the last ones; 33 min at 10 Hz)
    zenoh_fifo = 65536         # MAVLink samples waiting in Zenoh per rover fleet (back-pressure when full, no drops);
                               # each may pin its receive batch: an overloaded loop holds up to ~this many buffers
    inputs_per_tick_rovers = 256  # fleets of this many rovers or more apply what they heard once per tick, just
                               # before control, not every 10 ms (a batch's fixed cost paid once a tick); 1: always
"""

from __future__ import annotations

from dataclasses import dataclass

from fleetbase.config import setting

MIB = 1 << 20


@dataclass(frozen=True)
class LimitsSettings:
    """The [limits] section (sizes in MiB, times in wall-clock seconds)."""

    recording_mib: float = setting(64.0, gt=0)
    tlog_segment_mib: float = setting(64.0, gt=0)
    tlog_total_mib: float = setting(1024.0, gt=0)
    inbox_max: int = setting(65536, ge=16)
    map_queries_max: int = setting(64, ge=1)
    retry_min_s: float = setting(1.0, gt=0)
    retry_max_s: float = setting(30.0, gt=0)
    hold_confirm_s: float = setting(2.0, ge=0)
    stop_grace_s: float = setting(8.0, gt=0)
    stats_samples: int = setting(20000, ge=100)
    zenoh_fifo: int = setting(65536, ge=256)
    inputs_per_tick_rovers: int = setting(256, ge=1)

    def __post_init__(self) -> None:
        if self.retry_max_s < self.retry_min_s:
            raise ValueError(f"retry_max_s ({self.retry_max_s}) must be >= retry_min_s ({self.retry_min_s})")
        if self.tlog_total_mib < self.tlog_segment_mib:
            raise ValueError(f"tlog_total_mib ({self.tlog_total_mib}) must be >= tlog_segment_mib "
                             f"({self.tlog_segment_mib})")


def recording_ticks(limits: LimitsSettings, rovers: int) -> int:
    """Ticks the recording ring holds: its MiB over one tick's record (t, ref x/y, and x, y, th, v, w
    per rover, float64)."""
    per_tick = 8 * (3 + 5 * rovers)
    return max(16, int(limits.recording_mib * MIB // per_tick))
