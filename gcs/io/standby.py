"""Hot standby: two (or more) `gcs run` with one config, one active, the others following.

Who is active is decided through Zenoh, and what keeps two actives from both steering
a rover is a fencing token the vehicle side checks (fleetbase.fence), so split brain
is excluded at the actuators by construction, whatever the election believes:

- The active ground station holds a liveliness token ``fleet/<F>/gcs/active/<epoch>/<name>``
  and publishes the mission state (gcs.fleet.mission_state) on ``fleet/<F>/gcs/state``
  every ``publish_every_s``; every ``save_every_s`` it saves it to ``[standby] state`` first
  (atomic writes, as the map store does). Every ground station also holds a member token
  ``fleet/<F>/gcs/member/<name>``: the active's status lists the standbys it can see. Every sample it puts on a rover's down key carries the token
  ``(epoch, name)`` as its Zenoh attachment.
- A standby decodes the rovers' telemetry like the active (its fleet state stays current)
  but sends nothing: no setpoints, no bring-up, no HOLD at exit, no status, no command
  queryable. It takes over when the active's token vanishes (a killed process: at once)
  or when no state came for ``takeover_s`` (a hung or cut-off active), with
  ``epoch = max(every epoch seen + 1, the saved one + 1, wall-clock ms)``, resuming the
  latest mission state it has (Zenoh's, else the file's).
- An active that sees a token or a state with a higher ``(epoch, name)`` steps down to
  standby at once. The rovers obey only the highest token they have seen, so during a
  partition of the two ground stations from each other (each believing itself the
  active one) every rover follows one of them, the newer, never both.
- At start every ground station is a standby for ``takeover_s`` (the liveliness history
  tells it whether an active exists): a restarted ex-active comes back as standby.

:class:`Election` is the decision without I/O (times are parameters); :class:`Standby` is
the shell part (Zenoh declarations, the file, the hooks `gcs run` calls).
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from fleetbase.fence import encode_token
from gcs.fleet.mission_state import MissionStateError, check_fits, decode, encode
from protocols import keys
from protocols import profile as P

log = logging.getLogger("gcs.standby")

ACTIVE, STANDBY = "active", "standby"


def default_instance() -> str:
    return f"{socket.gethostname()}-{os.getpid()}".replace("/", "_").replace(" ", "_")


@dataclass
class Election:
    """Active or standby, from what the other ground stations said; ``now_s`` is any monotonic clock."""

    instance: str
    takeover_s: float
    started_s: float
    role: str = STANDBY
    epoch: int = 0  # ours while active
    max_epoch: int = 0  # the highest epoch seen (ours, theirs, the saved state's)
    tokens: set = field(default_factory=set)  # live (epoch, instance) active tokens of the others
    last_state_s: float = -1e300  # when the latest state of another ground station arrived
    last_state_from: tuple | None = None  # its (epoch, instance)
    gone: set = field(default_factory=set)  # active tokens seen vanishing (a killed process)
    takeovers: int = 0
    stepdowns: int = 0

    @property
    def mine(self) -> tuple[int, str]:
        return (self.epoch, self.instance)

    def token(self, epoch: int, instance: str, present: bool) -> None:
        if instance == self.instance:
            return
        self.max_epoch = max(self.max_epoch, epoch)
        (self.tokens.add if present else self.tokens.discard)((epoch, instance))
        if not present:
            self.gone.add((epoch, instance))

    def state_seen(self, epoch: int, instance: str, now_s: float) -> None:
        if instance == self.instance:
            return
        self.max_epoch = max(self.max_epoch, epoch)
        self.last_state_s, self.last_state_from = now_s, (epoch, instance)
        if self.role == ACTIVE and (epoch, instance) > self.mine:
            self.tokens.add((epoch, instance))  # its token may be on its way: step down now

    def decide(self, now_s: float, wall_ms: int) -> str | None:
        """``"active"`` / ``"standby"`` when the role changes now, else None."""
        if self.role == ACTIVE:
            if any(t > self.mine for t in self.tokens):
                self.role = STANDBY
                self.stepdowns += 1
                # the newer active was heard just now (its token or state): give its states takeover_s to
                # arrive (a returning ex-active often gets the token first: it must not take over again)
                self.last_state_s, self.last_state_from = max(self.last_state_s, now_s), max(self.tokens)
                return STANDBY
            return None
        if now_s - self.started_s < self.takeover_s:
            return None  # the liveliness history and a first state still have time to arrive
        quiet_s = now_s - self.last_state_s
        # at once when no active has a token: none ever spoke, or the one whose state came last lost its
        # token (killed). States without a token (its liveliness not here yet: a router mesh can bring the
        # states first) are an active all the same: wait for takeover_s of silence then
        vanished = self.last_state_from is None or self.last_state_from in self.gone
        if (not self.tokens and vanished) or quiet_s >= self.takeover_s:
            self.epoch = max(self.max_epoch + 1, int(wall_ms))
            self.max_epoch = self.epoch
            self.role = ACTIVE
            self.takeovers += 1
            return ACTIVE
        return None


class Standby:
    """The shell part: Zenoh tokens and subscribers, the state file, the hooks of gcs.io.service."""

    def __init__(self, session, cfg, shell) -> None:
        s = cfg.standby
        self.cfg, self.settings, self.shell = cfg, s, shell
        self.instance = s.instance or default_instance()
        self.election = Election(self.instance, s.takeover_s, time.monotonic())
        self.session, self.fleet_name = session, cfg.fleet
        self._lock = threading.Lock()
        self._latest: dict | None = None  # the newest state of another ground station
        self._latest_rx = 0.0
        self._token = None
        self.counts = {"states_in": 0, "states_out": 0, "states_bad": 0, "saves": 0, "save_failures": 0}
        self._next_pub = self._next_save = 0.0
        self._mirrored: dict | None = None  # the last state of another ground station saved to our file
        saved = self._load_file()
        if saved is not None:
            self.election.max_epoch = max(self.election.max_epoch, int(saved.get("epoch", 0)))
        self._pub = session.declare_publisher(keys.gcs_state(cfg.fleet))
        self._sub = session.declare_subscriber(keys.gcs_state(cfg.fleet), self._on_state)
        self._live = session.liveliness().declare_subscriber(keys.gcs_active(cfg.fleet), self._on_token, history=True)
        self.members: set[str] = set()  # the other ground stations' member tokens (the standbys of an active)
        self._member = session.liveliness().declare_token(keys.gcs_member(cfg.fleet, self.instance))
        self._members = session.liveliness().declare_subscriber(keys.gcs_member(cfg.fleet), self._on_member,
                                                                history=True)
        log.info("standby %r: waiting %.2f s for an active ground station of fleet %r", self.instance, s.takeover_s,
                 cfg.fleet)

    @property
    def active(self) -> bool:
        return self.election.role == ACTIVE

    # ------------------------------------------------------------ Zenoh threads

    def _on_token(self, sample) -> None:
        import zenoh

        parts = str(sample.key_expr).split("/")
        try:
            epoch, inst = int(parts[-2]), parts[-1]
        except (ValueError, IndexError):
            return
        with self._lock:
            self.election.token(epoch, inst, sample.kind == zenoh.SampleKind.PUT)

    def _on_member(self, sample) -> None:
        import zenoh

        name = str(sample.key_expr).rsplit("/", 1)[-1]
        if name != self.instance:
            with self._lock:
                (self.members.add if sample.kind == zenoh.SampleKind.PUT else self.members.discard)(name)

    def _on_state(self, sample) -> None:
        rx = time.monotonic()
        try:
            st = decode(sample.payload.to_bytes())
            epoch = int(st["epoch"])
        except (MissionStateError, KeyError, TypeError, ValueError):
            with self._lock:
                self.counts["states_bad"] += 1
            return
        with self._lock:
            if st["instance"] == self.instance:
                return
            self.counts["states_in"] += 1
            self.election.state_seen(epoch, st["instance"], rx)
            self._latest, self._latest_rx = st, rx

    # ------------------------------------------------------------ loop thread

    def poll(self, now_mono: float) -> bool:
        """Once per tick, before it: decide the role, act on a change, publish the state when
        active. Returns whether this ground station is active (ticks and sends)."""
        with self._lock:
            change = self.election.decide(now_mono, int(time.time() * 1000))
            latest = self._latest
        if change == ACTIVE:
            self._take_over(latest, now_mono)
        elif change == STANDBY:
            self._step_down()
        elif not self.active and latest is not None and latest is not self._mirrored and now_mono >= self._next_save:
            # a standby keeps the file current too: restarted alone, it resumes the newest mission state
            self._next_save = now_mono + self.settings.save_every_s
            self._mirrored = latest
            if self.settings.state is not None:
                self.shell.guard.call("standby.save", self._save, encode(latest, latest["wall_s"], latest["instance"]))
        return self.active

    def after_tick(self, now_mono: float) -> None:
        """Active: the mission state, saved then published, every publish_every_s."""
        if not self.active or now_mono < self._next_pub:
            return
        self._next_pub = now_mono + self.settings.publish_every_s
        sh = self.shell
        st = sh.station.export_mission(sh.fleet_now(now_mono), self.election.epoch)
        data = encode(st, time.time(), self.instance)
        if self.settings.state is not None and now_mono >= self._next_save:
            self._next_save = now_mono + self.settings.save_every_s
            sh.guard.call("standby.save", self._save, data)
        self._pub.put(data)
        self.counts["states_out"] += 1

    def status(self) -> dict:
        e = self.election
        with self._lock:
            return {"instance": self.instance, "role": e.role, "epoch": e.epoch if self.active else None,
                    "peers": sorted(self.members), "takeovers": e.takeovers, "stepdowns": e.stepdowns, **self.counts}

    def close(self) -> None:
        for d in (self._token, self._live, self._sub, self._pub, self._member, self._members):
            if d is not None:
                try:
                    d.undeclare()
                except Exception:  # noqa: BLE001 - the session may be closed already
                    pass
        self._token = self._live = self._sub = self._pub = self._member = self._members = None

    # ------------------------------------------------------------ transitions

    def _take_over(self, latest: dict | None, now_mono: float) -> None:
        sh, e = self.shell, self.election
        st, source = latest, "the active's last state on Zenoh"
        saved = self._load_file()
        if saved is not None and (st is None or saved["wall_s"] > st["wall_s"]):
            st, source = saved, f"the state file {self.settings.state}"
        token = encode_token(e.epoch, self.instance)
        for link in sh.links:
            if hasattr(link, "attachment"):
                link.attachment = token
        resumed = "a new mission (no mission state)"
        if st is not None:
            now_s = sh.fleet_now(now_mono)
            # the rovers drove on their last setpoints meanwhile, for at most their setpoint timeout
            advance_s = min(max(0.0, time.time() - st["wall_s"]), P.SETPOINT_TIMEOUT_S) * sh.factor
            try:
                check_fits(sh.fleet, st)
                sh.station.import_mission(st, now_s, advance_s)
                resumed = (f"mission time {st['t_s'] + advance_s:.1f} s, s_ref {st['s_ref'] + sh.fleet.mission.v_d * advance_s:.1f}"
                           if st["t_s"] is not None else "a mission not started yet") + f" from {source}"
            except MissionStateError as exc:
                resumed = f"a new mission: the mission state of {source} does not fit ({exc})"
        self._token = self.session.liveliness().declare_token(keys.gcs_active(self.fleet_name, e.epoch, self.instance))
        sh.on_role(True)
        self._next_pub = 0.0
        log.warning("standby %r takes over as ACTIVE, epoch %d: %s", self.instance, e.epoch, resumed)

    def _step_down(self) -> None:
        if self._token is not None:
            try:
                self._token.undeclare()
            except Exception:  # noqa: BLE001
                pass
            self._token = None
        self.shell.on_role(False)
        with self._lock:
            newer = max(self.election.tokens, default=None)
            # another's state from before our own active time is older than our file: neither mirror it
            # over the file nor resume from it (a takeover right after this uses the file)
            self._latest = self._mirrored = None
        log.warning("%r steps down to STANDBY: %s is active with a newer epoch", self.instance, newer)

    # ------------------------------------------------------------ the file

    def _save(self, data: bytes) -> None:
        from gcs.mapping.store import atomic_write_bytes

        atomic_write_bytes(self.settings.state, data)
        self.counts["saves"] += 1

    def _load_file(self) -> dict | None:
        path: Path | None = self.settings.state
        if path is None or not path.exists():
            return None
        try:
            return decode(path.read_bytes())
        except (OSError, MissionStateError) as exc:
            log.warning("mission state %s unreadable (%s): ignored", path, exc)
            return None
