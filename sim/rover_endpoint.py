"""Sans-I/O MAVLink endpoint for MANY simulated ArduPilot-like rovers.

State lives in arrays of shape (N,) (pose, speed, mode, armed, target, stream
schedule); physics is vectorised (``sim.kinematics``). Only the per-message
MAVLink handling loops, over messages. Time is always a parameter ``now_s``
(any monotonic seconds; the process passes ``time.monotonic()``-based time);
randomness comes from the ``numpy.random.Generator`` given for faults.

Use::

    fleet = RoverFleet(sysids=[1, 2], starts=[(0, 0, 0), (5, 0, 0)], now_s=t0)
    out = fleet.receive(data, now_s)           # bytes from the GCS -> replies
    out += fleet.tick(now_s)                   # physics + due telemetry
    for sysid, frame in out: send(sysid, frame)

``receive(data, now_s, via=sysid)`` is for a per-rover link (Zenoh
``.../rover/<sysid>/mavlink/down``: frames addressed to other systems are
dropped); ``via=None`` is the one shared link (a UDP socket carrying all
rovers). Each link gets its own parser (datagram mode: every call holds whole
frames). Outgoing frames are ``(sysid, bytes)``; each rover has its own encoder
and sequence counter.

Behaviour (ArduPilot Rover, see protocols/profile.py and sim/rover_modes.py):
boots disarmed in HOLD; arms on COMMAND_LONG 400; mode by DO_SET_MODE 176 or
SET_MODE; takes SET_POSITION_TARGET_LOCAL_NED speed/turn-rate setpoints only in
GUIDED while armed; stops 3 s after the last one; HEARTBEAT at 1 Hz always,
GLOBAL_POSITION_INT and ATTITUDE at 4 Hz and SYS_STATUS at 1 Hz by default,
LOCAL_POSITION_NED only when requested with SET_MESSAGE_INTERVAL (511);
COMMAND_ACK ACCEPTED / DENIED / UNSUPPORTED / FAILED. Acts only on frames for
its own sysid: on a rover's own link (``via``) a broadcast (target_system 0)
moves that rover alone. MAVLink 2 signing as ArduPilot once a key is set
(``signing_key=`` or SETUP_SIGNING): signs what it sends, drops unsigned,
wrong-key and replayed frames (counted in ``link_counters()``); the shell
clocks it with ``advance_signing(wall_s)``.

Latency receipts: every speed/turn-rate setpoint that reaches a rover is
recorded as (sysid, stamp_ms = the setpoint's time_boot_ms, rx_s = now_s) and
can be drained with ``drain_receipts()``; with now_s = time.monotonic() the
latency is ``(rx_s * 1000 - stamp_ms) % 2**32`` ms (see protocols/README.md).
"""

from __future__ import annotations

import heapq
import itertools
import math
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from protocols import profile as P
from protocols.codec import CommandLong, MavCodec, PositionTargetLocalNed, SetMode, SetupSigning, Signing
from protocols.frames import WorldFrame
from protocols.keys import validate_sysid
from sim.kinematics import VehicleLimits, limit_command, unicycle_step
from sim.plant import ArduPilotParams, Plant
from sim.rover_batch import position_frames
from sim.rover_modes import MODE_INPUTS, Action, Input, transition

Outgoing = tuple[int, bytes]

#: Streams a rover sends; column order of the schedule arrays.
STREAMS: tuple[int, ...] = (
    P.MSG_ID_HEARTBEAT,
    P.MSG_ID_GLOBAL_POSITION_INT,
    P.MSG_ID_ATTITUDE,
    P.MSG_ID_SYS_STATUS,
    P.MSG_ID_LOCAL_POSITION_NED,
)
_COL = {mid: k for k, mid in enumerate(STREAMS)}
assert STREAMS[:2] == (P.MSG_ID_HEARTBEAT, P.MSG_ID_GLOBAL_POSITION_INT)  # sim.rover_batch.position_frames

#: Default intervals in seconds (inf = not streamed until requested).
DEFAULT_INTERVALS_S: dict[int, float] = {
    P.MSG_ID_HEARTBEAT: P.HEARTBEAT_INTERVAL_S,
    P.MSG_ID_GLOBAL_POSITION_INT: 0.25,
    P.MSG_ID_ATTITUDE: 0.25,
    P.MSG_ID_SYS_STATUS: 1.0,
    P.MSG_ID_LOCAL_POSITION_NED: math.inf,
}

TIMEOUT_TEXT = "target not received last 3secs, stopping"
ACC_IGNORE_TEXT = "Ignoring SET_POSITION_TARGET_LOCAL_NED; set ACC_IGNORE in mask"
NO_POSITION_TEXT = "PreArm: Need Position Estimate"  # Rover AP_Arming_Rover::gps_checks
_MODE_BY_NUMBER = {int(m): inp for inp, m in MODE_INPUTS.items()}
_IN_KEY = {inp: f"in_{inp.name}" for inp in Input}  # stats keys (Enum.name is a slow property)
_MODE_ENUM = {int(m): m for m in P.RoverMode}


@dataclass(frozen=True)
class Faults:
    """Fault knobs (all off by default). Probabilities are per datagram."""

    rx_loss: float = 0.0  # drop an incoming datagram
    tx_loss: float = 0.0  # drop an outgoing frame
    delay_s: float = 0.0  # added one-way delay, both directions
    tx_bad_bytes: float = 0.0  # replace an outgoing frame by junk bytes of the same length
    rx_bad_bytes: float = 0.0  # corrupt one byte of an incoming datagram

    def __post_init__(self) -> None:
        for name in ("rx_loss", "tx_loss", "tx_bad_bytes", "rx_bad_bytes"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"Faults.{name} must be a probability in [0, 1], got {v!r}")
        if not (math.isfinite(self.delay_s) and self.delay_s >= 0):
            raise ValueError(f"Faults.delay_s must be >= 0, got {self.delay_s!r}")

    @property
    def any(self) -> bool:
        return any((self.rx_loss, self.tx_loss, self.delay_s, self.tx_bad_bytes, self.rx_bad_bytes))


@dataclass
class _Delayed:
    heap: list = field(default_factory=list)
    seq: itertools.count = field(default_factory=itertools.count)

    def push(self, due_s: float, item) -> None:
        heapq.heappush(self.heap, (due_s, next(self.seq), item))

    def pop_due(self, now_s: float) -> list:
        out = []
        while self.heap and self.heap[0][0] <= now_s:
            out.append(heapq.heappop(self.heap)[2])
        return out


class RoverFleet:
    """N simulated rovers behind one sans-I/O MAVLink endpoint.

    ``starts``: (N, 3) world poses ``x, y, theta_rad`` (units, ENU, CCW).
    ``frame`` maps world units to metres / lat-lon; ``limits`` are the
    vehicle's physical limits in world units. Each rover's LOCAL_POSITION_NED
    origin (its "EKF origin") is its start position.
    """

    def __init__(
        self,
        sysids: Sequence[int],
        starts,
        *,
        now_s: float,
        frame: WorldFrame | None = None,
        limits: VehicleLimits | None = None,
        faults: Faults | None = None,
        rng: np.random.Generator | None = None,
        intervals_s: dict[int, float] | None = None,
        max_receipts: int = 1_000_000,
        signing_key: bytes | None = None,
        plant: str = "unicycle",
    ) -> None:
        sysids = [validate_sysid(s) for s in sysids]  # MAVLink: 1..255 per network
        if not sysids:
            raise ValueError("at least one sysid is needed")
        if len(set(sysids)) != len(sysids):
            dup = sorted(s for s, c in Counter(sysids).items() if c > 1)
            raise ValueError(f"duplicate sysids: {dup}")
        starts = np.asarray(starts, dtype=float)
        if starts.shape != (len(sysids), 3) or not np.all(np.isfinite(starts)):
            raise ValueError(f"starts must be finite (N, 3) = ({len(sysids)}, 3) x, y, theta; got shape {starts.shape}")
        self.frame = frame or WorldFrame()
        self.limits = limits or VehicleLimits()
        self.faults = faults or Faults()
        if self.faults.any and rng is None:
            raise ValueError("faults need a seeded numpy Generator (rng=np.random.default_rng(seed))")
        self.rng = rng
        n = len(sysids)
        self.sysids = np.array(sysids, dtype=int)
        self._index = {s: i for i, s in enumerate(sysids)}
        # MAVLink 2 signing as ArduPilot does it once a key is set: every frame sent is signed, every
        # frame received must be signed with the key (unsigned / wrong key / replayed: dropped, counted in
        # link_counters). One Signing per rover (its own key: SETUP_SIGNING sets it) plus one for the shared link.
        self.signing: list[Signing | None] = [None if signing_key is None else Signing(signing_key) for _ in sysids]
        self._shared_signing = None if signing_key is None else Signing(signing_key)
        self._encoders = [MavCodec(system_id=s, component_id=P.AUTOPILOT_COMPONENT_ID, signing=sg)
                          for s, sg in zip(sysids, self.signing)]
        self._links: dict[int | None, MavCodec] = {}
        self.boot_s = float(now_s)
        self._last_tick_s = float(now_s)
        # pose and motion (world units)
        self.x, self.y, self.theta = starts[:, 0].copy(), starts[:, 1].copy(), starts[:, 2].copy()
        self.origin_x, self.origin_y = self.x.copy(), self.y.copy()
        self.v = np.zeros(n)
        self.omega = np.zeros(n)
        # "unicycle": limit_command + unicycle_step below; "ardupilot": sim/plant.py's firmware-like loops,
        # with the firmware's own latency: the SITL fit's 0.06 s less the 25 Hz telemetry's mean age
        self.plant = None if plant == "unicycle" else Plant(plant, (n,), self.limits, dt_s=0.005,
                                                             params=ArduPilotParams(delay_s=0.04),
                                                             metres_per_unit=self.frame.metres_per_unit)
        # mode / arming / target
        self.mode = np.full(n, int(P.RoverMode.HOLD), dtype=int)
        self.armed = np.zeros(n, dtype=bool)
        self.arming_checks_fail = np.zeros(n, dtype=bool)  # fault knob: make ARM fail
        # the EKF has a position (knob; False as ArduPilot while its EKF settles): GUIDED refused while
        # armed, arming in GUIDED refused with "PreArm: Need Position Estimate" (sim/rover_modes.py)
        self.position_ok = np.ones(n, dtype=bool)
        self.has_target = np.zeros(n, dtype=bool)
        self.target_v = np.zeros(n)  # world units/s
        self.target_omega = np.zeros(n)  # rad/s CCW
        self.last_setpoint_s = np.full(n, -math.inf)
        self.last_setpoint_stamp_ms = np.zeros(n, dtype=np.int64)
        # telemetry schedule
        iv = dict(DEFAULT_INTERVALS_S)
        if intervals_s:
            for mid, val in intervals_s.items():
                if mid not in _COL:
                    raise ValueError(f"message id {mid} is not a stream a rover sends ({sorted(_COL)})")
                iv[mid] = float(val)
        self.default_intervals_s = iv
        self.interval_s = np.tile(np.array([iv[m] for m in STREAMS]), (n, 1))
        # stagger the rovers' phases so a big fleet does not burst
        phase = (np.arange(n) / n)[:, None]
        self.next_due_s = self.boot_s + phase * np.where(np.isfinite(self.interval_s), self.interval_s, 0.0)
        # bookkeeping
        self.stats: Counter[str] = Counter()
        self._receipts: list[tuple[int, int, float]] = []
        #: setpoint timeout entries since the last drain_timeouts(): (sysid, entry_s, last_setpoint_s, speed)
        self.timeouts: list[tuple[int, float, float, float]] = []
        self._max_receipts = int(max_receipts)
        self._rx_delayed = _Delayed()
        self._tx_delayed = _Delayed()

    # ------------------------------------------------------------------ access

    @property
    def n(self) -> int:
        return len(self.sysids)

    def index(self, sysid: int) -> int:
        try:
            return self._index[sysid]
        except KeyError:
            raise KeyError(f"no rover with sysid {sysid}") from None

    def time_boot_ms(self, now_s: float) -> int:
        return int((now_s - self.boot_s) * 1000.0) % P.TIME_BOOT_MS_MODULUS

    def link_counters(self) -> dict[str, dict[str, int]]:
        """Parser counters per link ("shared" or the sysid of a per-rover link)."""
        return {("shared" if k is None else str(k)): c.counters.as_dict() for k, c in self._links.items()}

    def advance_signing(self, wall_s: float) -> None:
        """Signing timestamps follow the wall clock (``time.time()``), as ArduPilot's follow GPS time."""
        for sg in (*self.signing, self._shared_signing):
            if sg is not None:
                sg.advance(wall_s)

    def drain_receipts(self) -> np.ndarray:
        """Setpoint receipts since the last call: array of shape (K, 3) with
        columns sysid, stamp_ms (GCS time_boot_ms), rx_s (now_s at receipt)."""
        r = np.array(self._receipts, dtype=float).reshape(-1, 3)
        self._receipts = []
        return r

    def drain_timeouts(self) -> list[tuple[int, float, float, float]]:
        """Setpoint timeouts since the last call: (sysid, entry_s = the exact deadline, last_setpoint_s,
        speed at the entry in world units/s), in the ``now_s`` clock."""
        out, self.timeouts = self.timeouts, []
        return out

    # ----------------------------------------------------------------- receive

    def receive(self, data: bytes, now_s: float, *, via: int | None = None) -> list[Outgoing]:
        """Bytes from the GCS (one datagram / Zenoh sample). Returns the replies
        (COMMAND_ACK, STATUSTEXT) as (sysid, frame). ``via``: the sysid whose
        own link this came in on, or None for the shared link."""
        f = self.faults
        if f.any:
            if f.rx_loss and self.rng.random() < f.rx_loss:
                self.stats["rx_lost"] += 1
                return []
            if f.rx_bad_bytes and data and self.rng.random() < f.rx_bad_bytes:
                b = bytearray(data)
                b[int(self.rng.integers(len(b)))] ^= int(self.rng.integers(1, 256))
                data = bytes(b)
                self.stats["rx_corrupted"] += 1
            if f.delay_s:
                self._rx_delayed.push(now_s + f.delay_s, (bytes(data), via))
                return []
        return self._process(data, now_s, via)

    def _link(self, via: int | None) -> MavCodec:
        codec = self._links.get(via)
        if codec is None:
            if via is None:
                codec = MavCodec(system_id=int(self.sysids[0]), component_id=P.AUTOPILOT_COMPONENT_ID,
                                 accept_targets=set(self._index), datagrams=True, signing=self._shared_signing)
            else:
                codec = MavCodec(system_id=via, component_id=P.AUTOPILOT_COMPONENT_ID, datagrams=True,
                                 signing=self.signing[self.index(via)])
            self._links[via] = codec
        return codec

    def _process(self, data: bytes, now_s: float, via: int | None) -> list[Outgoing]:
        out: list[Outgoing] = []
        for ev in self._link(via).feed(data):
            if isinstance(ev, PositionTargetLocalNed):
                self._on_setpoint(ev, now_s, out, via)
            elif isinstance(ev, CommandLong):
                self._on_command(ev, now_s, out, via)
            elif isinstance(ev, SetMode):
                self._on_set_mode(ev, out, via)
            elif isinstance(ev, SetupSigning):
                self._on_setup_signing(ev, via)
            else:
                self.stats[f"ignored_{type(ev).__name__}"] += 1
        return self._emit(out, now_s)

    def _targets(self, target_system: int, via: int | None = None) -> list[int]:
        """The rovers a frame addressed to ``target_system`` acts on. On a rover's own link
        (``via``) only that rover, broadcast (0) included: a frame on one rover's key never
        moves another. On the shared link 0 is every rover, as on one radio network."""
        if via is not None:
            return [self._index[via]] if target_system in (0, via) else []
        if target_system == 0:
            return list(range(self.n))  # broadcast
        i = self._index.get(target_system)
        return [] if i is None else [i]

    def _on_setup_signing(self, ev: SetupSigning, via: int | None) -> None:
        """SETUP_SIGNING as ArduPilot handles it: store the key and start signing at once (an
        all-zero key with timestamp 0 turns signing off). With a key already set the frame got
        here only if it was signed with that key."""
        off = ev.initial_timestamp == 0 and not any(ev.secret_key)
        if not off and not any(ev.secret_key):
            self.stats["setup_signing_zero_key"] += 1
            return
        for i in self._targets(ev.target_system, via):
            sg = None if off else Signing(ev.secret_key, timestamp=ev.initial_timestamp)
            self.signing[i] = sg
            self._encoders[i].signing = sg
            codec = self._links.get(int(self.sysids[i]))
            if codec is not None:
                codec.signing = sg
            self.stats["signing_off" if off else "signing_set"] += 1
        if via is None and self._targets(ev.target_system):
            self._shared_signing = None if off else Signing(ev.secret_key, timestamp=ev.initial_timestamp)
            if None in self._links:
                self._links[None].signing = self._shared_signing

    def _apply(self, i: int, inp: Input) -> tuple[P.MavResult | None, Action]:
        """Run one input through the transition table for rover index i."""
        m = int(self.mode[i])
        state = (_MODE_ENUM[m] if m in _MODE_ENUM else P.RoverMode(m), bool(self.armed[i]))
        result, (mode, armed), action = transition(state, inp)
        self.mode[i] = int(mode)
        self.armed[i] = armed
        if action is Action.STOP:
            self.has_target[i] = False
        self.stats[_IN_KEY[inp]] += 1
        return result, action

    def _ack(self, i: int, command: int, result: P.MavResult, src, out: list[Outgoing]) -> None:
        self.stats[f"ack_{P.MavResult(result).name}"] += 1
        out.append((int(self.sysids[i]), self._encoders[i].command_ack(
            command=command, result=result, target_system=src.sysid, target_component=src.compid)))

    def _on_setpoint(self, ev: PositionTargetLocalNed, now_s: float, out: list[Outgoing], via=None) -> None:
        for i in self._targets(ev.target_system, via):
            if self.has_target[i] and now_s - self.last_setpoint_s[i] > P.SETPOINT_TIMEOUT_S:
                self._advance(now_s, out)  # its timeout passed since the last tick: at its deadline, first
            if len(self._receipts) < self._max_receipts:
                self._receipts.append((int(self.sysids[i]), ev.time_boot_ms, now_s))
            if ev.coordinate_frame not in P.SETPOINT_ACCEPTED_FRAMES:
                self.stats["setpoint_bad_frame"] += 1
                continue
            if not ev.acceleration_ignored:
                self.stats["setpoint_acc_not_ignored"] += 1
                out.append((int(self.sysids[i]), self._encoders[i].statustext(
                    severity=P.MAV_SEVERITY_INFO, text=ACC_IGNORE_TEXT)))
                continue
            if not ev.is_speed_turn_rate:
                self.stats["setpoint_unsupported_mask"] += 1  # position / heading targets: not simulated
                continue
            if self._apply(i, Input.SETPOINT)[1] is not Action.TAKE_SETPOINT:
                self.stats["setpoint_ignored"] += 1
                continue
            mpu = self.frame.metres_per_unit
            speed_max_m_s = self.limits.max_speed * mpu
            fwd = max(-speed_max_m_s, min(speed_max_m_s, ev.forward_m_s))
            # WorldFrame.mavlink_to_command for one setpoint, in plain floats (the numpy round trip
            # was a quarter of the sim's per-setpoint time; same IEEE operations, same values)
            v, w = float(fwd) / mpu, -float(ev.yaw_rate_rad_s)
            self.target_v[i], self.target_omega[i] = v, w
            self.has_target[i] = True
            self.last_setpoint_s[i] = now_s
            self.last_setpoint_stamp_ms[i] = ev.time_boot_ms
            self.stats["setpoint_taken"] += 1

    def _on_command(self, ev: CommandLong, now_s: float, out: list[Outgoing], via=None) -> None:
        targets = self._targets(ev.target_system, via)
        cmd, p = ev.command, ev.params
        for i in targets:
            if cmd == P.MAV_CMD_COMPONENT_ARM_DISARM:
                if p[0] == 1.0:
                    no_pos = not self.position_ok[i] and int(self.mode[i]) == int(P.RoverMode.GUIDED)
                    if no_pos and not self.armed[i]:
                        out.append((int(self.sysids[i]), self._encoders[i].statustext(
                            severity=P.MAV_SEVERITY_WARNING, text=NO_POSITION_TEXT)))
                    fail = self.arming_checks_fail[i] or no_pos
                    result = self._apply(i, Input.ARM_CHECKS_FAIL if fail else Input.ARM)[0]
                elif p[0] == 0.0:
                    result = self._apply(i, Input.DISARM)[0]
                else:
                    result = P.MavResult.UNSUPPORTED
            elif cmd == P.MAV_CMD_DO_SET_MODE:
                result = self._mode_request(i, p[0], p[1])
            elif cmd == P.MAV_CMD_SET_MESSAGE_INTERVAL:
                result = self._set_interval(i, p[0], p[1], now_s)
            else:
                result = P.MavResult.UNSUPPORTED  # incl. MAV_CMD_NAV_SET_YAW_SPEED (213)
            self._ack(i, cmd, result, ev, out)

    def _on_set_mode(self, ev: SetMode, out: list[Outgoing], via=None) -> None:
        for i in self._targets(ev.target_system, via):
            result = self._mode_request(i, ev.base_mode, ev.custom_mode)
            self._ack(i, P.SET_MODE_ACK_COMMAND, result, ev, out)

    def _mode_request(self, i: int, base_mode: float, custom_mode: float) -> P.MavResult:
        if not (math.isfinite(base_mode) and math.isfinite(custom_mode)):
            return self._apply(i, Input.MODE_NOT_CUSTOM)[0]
        if not int(base_mode) & P.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return self._apply(i, Input.MODE_NOT_CUSTOM)[0]
        number = int(custom_mode) if float(custom_mode).is_integer() else -1
        inp = _MODE_BY_NUMBER.get(number, Input.MODE_UNKNOWN)
        if inp is Input.MODE_GUIDED and not self.position_ok[i]:
            inp = Input.MODE_GUIDED_NO_POSITION
        return self._apply(i, inp)[0]

    def _set_interval(self, i: int, msg_id: float, interval_us: float, now_s: float) -> P.MavResult:
        if not (math.isfinite(msg_id) and math.isfinite(interval_us)) or not float(msg_id).is_integer():
            return P.MavResult.DENIED
        col = _COL.get(int(msg_id))
        if col is None:
            return P.MavResult.FAILED  # not a message this rover can stream
        if int(msg_id) == P.MSG_ID_HEARTBEAT:
            return P.MavResult.DENIED  # the heartbeat stays at 1 Hz
        if interval_us == P.MESSAGE_INTERVAL_DISABLE_US:
            self.interval_s[i, col] = math.inf
        elif interval_us == P.MESSAGE_INTERVAL_DEFAULT_US:
            self.interval_s[i, col] = self.default_intervals_s[int(msg_id)]
        elif interval_us > 0:
            self.interval_s[i, col] = interval_us / 1e6
        else:
            return P.MavResult.DENIED
        self.next_due_s[i, col] = now_s
        self.stats["intervals_set"] += 1
        return P.MavResult.ACCEPTED

    # -------------------------------------------------------------------- tick

    def tick(self, now_s: float) -> list[Outgoing]:
        """Advance physics to ``now_s`` and return the telemetry due (plus any
        delayed traffic whose time has come)."""
        out: list[Outgoing] = []
        for data, via in self._rx_delayed.pop_due(now_s):
            out += self._process(data, now_s, via)
        self._advance(now_s, out)
        out += self._emit(self._telemetry(now_s), now_s)
        out += self._tx_delayed.pop_due(now_s)
        return out

    def _physics(self, now_s: float, dt: float, out: list[Outgoing]) -> None:
        """Motion from ``now_s - dt`` to ``now_s``. A rover's setpoint timeout takes effect at its exact
        deadline (last setpoint + 3 s), not at the tick that notices it: the step is split there (the
        rover drives on its setpoint up to the deadline and decelerates from it), as ArduPilot checks
        it in its fast loop. Each entry is recorded for :meth:`drain_timeouts`."""
        t = now_s - dt
        deadline = self.last_setpoint_s + P.SETPOINT_TIMEOUT_S
        due = self.has_target & (deadline < now_s)
        for t_d in np.unique(deadline[due]):  # sorted; usually none
            if t_d > t:
                self._integrate(float(t_d) - t)
                t = float(t_d)
            for i in np.flatnonzero(due & (deadline == t_d)):
                self.timeouts.append((int(self.sysids[i]), float(t_d), float(self.last_setpoint_s[i]),
                                      float(self.v[i])))
                self._apply(int(i), Input.SETPOINT_TIMEOUT)
                out.append((int(self.sysids[i]), self._encoders[i].statustext(
                    severity=P.MAV_SEVERITY_WARNING, text=TIMEOUT_TEXT)))
        if now_s > t:
            self._integrate(now_s - t)

    def _advance(self, now_s: float, out: list[Outgoing]) -> None:
        dt = now_s - self._last_tick_s
        if dt > 0:
            self._physics(now_s, dt, out)
            self._last_tick_s = now_s

    def _integrate(self, dt: float) -> None:
        driving = self.has_target & self.armed & (self.mode == int(P.RoverMode.GUIDED))
        v_cmd = np.where(driving, self.target_v, 0.0)
        w_cmd = np.where(driving, self.target_omega, 0.0)
        if self.plant is not None:
            self.x, self.y, self.theta, self.v, self.omega = self.plant.step(self.x, self.y, self.theta, v_cmd,
                                                                             w_cmd, dt)
            return
        self.v, self.omega = limit_command(v_cmd, w_cmd, self.v, self.limits, dt)
        self.x, self.y, self.theta = unicycle_step(self.x, self.y, self.theta, self.v, self.omega, dt)

    def _telemetry(self, now_s: float) -> list[Outgoing]:
        due = self.next_due_s <= now_s
        if not due.any():
            return []
        # next due: keep the phase (no drift); skip missed slots after a stall
        iv = self.interval_s
        finite = np.isfinite(iv) & due
        behind = np.where(finite, np.floor((now_s - self.next_due_s) / np.where(finite, iv, 1.0)) + 1.0, 0.0)
        self.next_due_s = np.where(finite, self.next_due_s + behind * np.where(finite, iv, 0.0), self.next_due_s)
        self.next_due_s = np.where(due & ~np.isfinite(iv), math.inf, self.next_due_s)
        tb = self.time_boot_ms(now_s)
        f = self.frame
        out: list[Outgoing] = []
        rows, cols = np.nonzero(due & np.isfinite(iv))
        if rows.size == 0:
            return out
        lat, lon, yaw = f.world_to_global(self.x, self.y, self.theta)
        lat, lon, yaw = np.atleast_1d(lat), np.atleast_1d(lon), np.atleast_1d(yaw)
        vn, ve = f.velocity_to_ned(self.v, self.theta)
        vn, ve = np.atleast_1d(vn), np.atleast_1d(ve)
        dropped = None
        gpi_ts: dict = {}  # signed: each rover's signing timestamp after its position frame
        gpi = position_frames(self, due & np.isfinite(iv), tb, lat, lon, vn, ve, yaw,
                              next_ts=gpi_ts)  # packed (and signed) at once (sim/rover_batch)
        for i, k in zip(rows.tolist(), cols.tolist()):
            enc = self._encoders[i]
            mid = STREAMS[k]
            if mid == P.MSG_ID_HEARTBEAT:
                frame = enc.rover_heartbeat(mode=int(self.mode[i]), armed=bool(self.armed[i]))
            elif mid == P.MSG_ID_GLOBAL_POSITION_INT and i in gpi:
                frame = gpi[i]
                enc._packer.seq = (enc._packer.seq + 1) % 256
                if gpi_ts:
                    enc.signing.timestamp = gpi_ts[i]
            elif mid == P.MSG_ID_GLOBAL_POSITION_INT:
                frame = enc.global_position_int(
                    time_boot_ms=tb, lat_deg=float(lat[i]), lon_deg=float(lon[i]), alt_m=f.home_alt_m,
                    relative_alt_m=0.0, vn_m_s=float(vn[i]), ve_m_s=float(ve[i]), vd_m_s=0.0,
                    heading_rad=float(yaw[i]))
            elif mid == P.MSG_ID_ATTITUDE:
                frame = enc.attitude(
                    time_boot_ms=tb, roll_rad=0.0, pitch_rad=0.0, yaw_rad=float(yaw[i]), roll_rate_rad_s=0.0,
                    pitch_rate_rad_s=0.0, yaw_rate_rad_s=-float(self.omega[i]))
            elif mid == P.MSG_ID_SYS_STATUS:
                if dropped is None:  # once per call, not per rover: O(links), not O(rovers x links)
                    dropped = sum(c.dropped for c in self._links.values())
                frame = enc.sys_status(voltage_v=12.6, battery_remaining_pct=100, errors_comm=min(dropped, 65535))
            else:  # LOCAL_POSITION_NED, relative to this rover's own origin
                k_m = f.metres_per_unit
                frame = enc.local_position_ned(
                    time_boot_ms=tb, north_m=float(self.y[i] - self.origin_y[i]) * k_m,
                    east_m=float(self.x[i] - self.origin_x[i]) * k_m, down_m=0.0,
                    vn_m_s=float(vn[i]), ve_m_s=float(ve[i]), vd_m_s=0.0)
            out.append((int(self.sysids[i]), frame))
        return out

    def _emit(self, out: list[Outgoing], now_s: float) -> list[Outgoing]:
        """Apply the outgoing faults (loss, junk, delay)."""
        f = self.faults
        if not f.any:
            return out
        kept: list[Outgoing] = []
        for sysid, frame in out:
            if f.tx_loss and self.rng.random() < f.tx_loss:
                self.stats["tx_lost"] += 1
                continue
            if f.tx_bad_bytes and self.rng.random() < f.tx_bad_bytes:
                frame = self.rng.integers(0, 256, len(frame), dtype=np.uint8).tobytes()
                self.stats["tx_junk"] += 1
            if f.delay_s:
                self._tx_delayed.push(now_s + f.delay_s, (sysid, frame))
            else:
                kept.append((sysid, frame))
        return kept

    # ------------------------------------------------------------ convenience

    def pose(self, sysid: int) -> tuple[float, float, float]:
        i = self.index(sysid)
        return float(self.x[i]), float(self.y[i]), float(self.theta[i])

    def state_of(self, sysid: int) -> tuple[P.RoverMode, bool]:
        i = self.index(sysid)
        return P.RoverMode(int(self.mode[i])), bool(self.armed[i])


def parse_starts(specs: Iterable[str]) -> list[tuple[float, float, float]]:
    """Parse ``"x,y,theta_deg"`` strings into world poses (theta in radians)."""
    poses = []
    for s in specs:
        parts = s.split(",")
        if len(parts) != 3:
            raise ValueError(f"start {s!r} must be x,y,theta_deg")
        try:
            x, y, th = (float(p) for p in parts)
        except ValueError:
            raise ValueError(f"start {s!r} must be three numbers x,y,theta_deg") from None
        if not all(math.isfinite(v) for v in (x, y, th)):
            raise ValueError(f"start {s!r} must be finite")
        poses.append((x, y, math.radians(th)))
    return poses
