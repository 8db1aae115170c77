"""`gcs run --config fleet.toml`: the ground-control service over the wire.

Discovers each rover by HEARTBEAT, requests telemetry, arms, switches to
GUIDED, runs the formation tick at a fixed rate and sends one speed/turn-rate
setpoint per rover per tick; publishes fleet status on Zenoh; records every
frame to a .tlog. Ctrl-C / SIGTERM: rovers to HOLD, then everything closed.
With an output directory it writes metrics.json and the figures of
`gcs simulate`, computed from the telemetry received.
"""

from __future__ import annotations

import faulthandler
import logging
import signal
import sys
import threading
from dataclasses import replace
from pathlib import Path

log = logging.getLogger("gcs.run")


def register(sub):
    p = sub.add_parser("run", help="run the ground-control service for a fleet (config TOML)")
    from gcs.data import arg_type, names

    p.add_argument("--config", type=arg_type("config"), required=True,
                   help=f"fleet config TOML, or a bundled example ({', '.join(names('config'))}: "
                   "gcs/data/fleet-<name>.toml, also deploy/fleet-<name>.toml in a checkout)")
    p.add_argument("--out", type=Path, help="write metrics.json + figures here at the end (overrides fleet.out)")
    p.add_argument("--duration-s", type=float, help="mission length in fleet-clock seconds (overrides fleet.duration_s)")
    p.add_argument("--time-factor", type=float, help="fleet-clock seconds per wall second (overrides fleet.time_factor)")
    p.add_argument("--tlog", type=Path, help=".tlog path (overrides fleet.tlog)")
    p.add_argument("--stats", type=Path, help="write loop timings (inputs/control/encode/send per tick, CPU) "
                   "as JSON here at exit (overrides fleet.stats)")
    p.add_argument("--no-figures", action="store_true", help="metrics.json only")
    p.add_argument("--fresh-map", action="store_true", help="with [map]: ignore the saved map state, start a new map")
    g = p.add_argument_group("Zenoh security (override the config's [security] table)")
    g.add_argument("--secrets", type=Path, metavar="DIR", help="secrets directory (`gcs secrets init DIR`)")
    g.add_argument("--role", help="whose credentials in DIR (default: [security] role, gcs)")
    g.add_argument("--insecure", action="store_true", help="plain tcp, no auth, no ACL: a throwaway local test only")
    p.set_defaults(func=run_command)


def _security_overrides(cfg, args):
    sec = cfg.security
    if getattr(args, "insecure", False):
        sec = replace(sec, insecure=True, secrets_dir=None)
    if getattr(args, "secrets", None):
        sec = replace(sec, secrets_dir=args.secrets.resolve(), insecure=False)
    if getattr(args, "role", None):
        sec = replace(sec, role=args.role)
    return replace(cfg, security=sec)


def _secrets_signing(cfg):
    """Without a [signing] table, a secrets directory's MAVLink key (DIR/mavlink-signing.key, made by
    `gcs secrets init`) turns signing on: the credentials that secure Zenoh secure MAVLink too."""
    sec = cfg.security
    if cfg.signing is not None or sec.insecure or sec.secrets_dir is None:
        return cfg
    from fleetbase.signing_key import DEFAULT_NAME, load_key_file
    from gcs.io.config import SigningSettings

    path = Path(sec.secrets_dir) / DEFAULT_NAME
    if not path.exists():
        return cfg
    return replace(cfg, signing=SigningSettings(key_file=path, key=load_key_file(path, "the secrets' signing key")))


def load(args):
    from gcs.cli import UsageError
    from gcs.io.config import ConfigError, load_config

    for name in ("duration_s", "time_factor"):
        v = getattr(args, name)
        if v is not None and not v > 0:
            raise UsageError(f"--{name.replace('_', '-')} must be > 0, got {v}")
    try:
        cfg = load_config(args.config, out=args.out, duration_s=args.duration_s, time_factor=args.time_factor,
                          tlog=args.tlog, stats=getattr(args, "stats", None))
    except ConfigError as exc:
        raise UsageError(str(exc)) from None
    if getattr(args, "fresh_map", False):
        if cfg.map is None:
            raise UsageError(f"--fresh-map: {args.config} has no [map] section")
        cfg = replace(cfg, map=replace(cfg.map, fresh=True))
    cfg = _secrets_signing(_security_overrides(cfg, args))
    if cfg.zenoh is not None:
        from gcs.io.config import zenoh_security

        zenoh_security(cfg)  # no credentials and not insecure: refuse to start (exit 2), before anything runs
    return cfg


def run_command(args) -> int:
    from gcs.cli import UsageError
    from gcs.io.config import ConfigError
    from fleetbase.links import LinkError
    from gcs.io.service import run_service
    from gcs.io.shutdown import StopSignals

    cfg = load(args)
    if not logging.getLogger().isEnabledFor(logging.INFO):
        logging.getLogger("gcs").setLevel(logging.INFO)
        logging.getLogger("fleetbase").setLevel(logging.INFO)  # the links' "connected" lines, as before
    # SIGUSR1 dumps every thread's stack to stderr: how to see where a service that does not stop is stuck
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    stop = threading.Event()
    # SIGINT / SIGTERM set `stop` from a thread (also while the loop is blocked in native code) and arm a
    # watchdog that exits with the stacks if closing takes longer than [limits] stop_grace_s (gcs.io.shutdown)
    with StopSignals(stop, cfg.limits.stop_grace_s) as sigs:
        try:
            result = run_service(cfg, stop, on_stop=lambda: sigs.got and log.info(
                "signal %s: stopping (rovers to HOLD first)", signal.Signals(sigs.got[0]).name))
        except ConfigError as exc:
            raise UsageError(str(exc)) from None
        except LinkError as exc:
            print(f"gcs run: error: {exc}", file=sys.stderr)
            return 1
    if cfg.out is not None:
        m = write_results(result, cfg, cfg.out, figures=not args.no_figures)
        if m is not None:
            from gcs.commands.simulate import _print_summary

            _print_summary(m, cfg.out)
    return 0


def trajectory(fleet):
    from gcs.trajectory import Trajectory

    t, x, y, th, v, w, rx, ry = fleet.trajectory_arrays()
    return Trajectory(t, x, y, th, v, w, rx, ry, tuple(s.name for s in fleet.slots))


def write_results(result, cfg, out: Path, figures: bool = True) -> dict | None:
    """metrics.json (+ figures) from the telemetry the GCS received."""
    from gcs.metrics import dumps, summarize

    fleet, sc = result.fleet, result.scenario
    out.mkdir(parents=True, exist_ok=True)
    if not fleet.recording:
        log.error("the mission never started (not all rovers became active): no metrics")
        return None
    tr = trajectory(fleet)
    m = summarize(tr, sc)
    m["controller"] = "fuzzy"
    m["scenario"] = str(cfg.scenario)
    from gcs.data import DEFAULT_GAINS_NAME, gains_path

    m["gains"] = str(cfg.gains) if cfg.gains else f"{gains_path(DEFAULT_GAINS_NAME)} (default)"
    m["source"] = "telemetry received over the wire (poses dead-reckoned to tick times)" if cfg.predict \
        else "telemetry received over the wire"
    st = fleet.status(fleet.last_tick_s)
    m["over_the_wire"] = {
        "config": cfg.source, "time_factor": cfg.time_factor, "tick_rate_hz": cfg.tick_rate_hz,
        "ticks": result.ticks, "late_ticks": result.late_ticks, "interrupted": result.interrupted,
        "rovers": {r["name"]: {"sysid": r["sysid"], "url": r["url"], "final_phase": r["phase"]} for r in st["rovers"]},
        "counts": st["counts"],
        # a bounded ring ([limits] recording_mib): with dropped > 0 the metrics cover its last `ticks` only
        "recording": fleet.recording.status(),
    }
    (out / "metrics.json").write_text(dumps(m))
    if figures:
        from gcs.lab import figures as fig
        from gcs.control.formation import RULES_DIR
        from gcs.control.fuzzy import load_rulebase

        fig.trajectories(tr, sc, out / "trajectories.png", f"Tracking paths over the wire ({sc.name})")
        fig.velocities(tr, out / "velocities.png", f"Forward velocities over the wire ({sc.name})", v_d=sc.v_d)
        fig.control_surfaces(load_rulebase(RULES_DIR / "leader.toml"), load_rulebase(RULES_DIR / "follower.toml"), out)
    return m
