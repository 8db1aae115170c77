"""The fencing token of a hot-standby ground-station pair, checked on the vehicle side.

Two `gcs run` (active and standby, gcs.io.standby) may both believe they are active for a
moment (a partition between them, a stalled active): what excludes split brain at the
actuators is this check, not the election. Every down-key sample an active ground station
puts carries a Zenoh *attachment* ``b"gcs-epoch/1 <epoch> <instance>"``; the vehicle side
(fleetbase.zenoh_fleet.ZenohVehicles: ``python -m sim.rover``; ``gcs bridge``) keeps, per
vehicle, the highest ``(epoch, instance)`` it has seen and drops every sample with a lower
one, and every sample without a token once it has seen one. A new active takes
``epoch = max(every epoch it saw + 1, wall-clock ms)``, so epochs only grow, across restarts
too, and two ground stations that claim at once are ordered by their instance names.

Pure: bytes in, accept / drop out, counters for the drops.
"""

from __future__ import annotations

PREFIX = b"gcs-epoch/1 "


def encode_token(epoch: int, instance: str) -> bytes:
    """The attachment of an active ground station's down-key samples."""
    if epoch < 0 or not instance or any(c.isspace() for c in instance):
        raise ValueError(f"bad fencing token: epoch {epoch!r}, instance {instance!r}")
    return PREFIX + f"{int(epoch)} {instance}".encode()


def decode_token(raw: bytes | None) -> tuple[int, str] | None:
    """``(epoch, instance)`` of an attachment; None without one; ValueError for junk."""
    if raw is None:
        return None
    if not raw.startswith(PREFIX):
        raise ValueError("not a gcs-epoch/1 token")
    epoch, _, instance = raw[len(PREFIX):].decode("ascii", "strict").partition(" ")
    if not epoch.isdigit() or not instance:
        raise ValueError("malformed gcs-epoch/1 token")
    return int(epoch), instance


class Fence:
    """Per vehicle: the highest token seen; ``accept(sysid, attachment)`` says whether a down
    sample may reach the vehicle. ``counts``: samples dropped by reason."""

    def __init__(self) -> None:
        self.current: dict[int, tuple[int, str]] = {}
        self.counts = {"stale_epoch": 0, "no_epoch": 0, "bad_token": 0, "epoch_changes": 0}

    def accept(self, sysid: int, attachment: bytes | None) -> bool:
        try:
            tok = decode_token(attachment)
        except (ValueError, UnicodeDecodeError):
            self.counts["bad_token"] += 1
            return False
        cur = self.current.get(sysid)
        if tok is None:
            if cur is None:
                return True  # no standby pair has spoken to this vehicle: a plain ground station
            self.counts["no_epoch"] += 1
            return False
        if cur is None or tok > cur:
            if cur is not None:
                self.counts["epoch_changes"] += 1
            self.current[sysid] = tok
            return True
        if tok == cur:
            return True
        self.counts["stale_epoch"] += 1
        return False
