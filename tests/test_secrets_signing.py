"""The credentials that secure Zenoh secure MAVLink too: with `--secrets DIR` and no [signing]
table, `gcs run` and `python -m sim.rover` sign with DIR/mavlink-signing.key; --insecure, an
explicit [signing] table or --signing-key-file win."""

from __future__ import annotations

import shutil
from pathlib import Path

from fleetbase.signing_key import DEFAULT_NAME, load_key_file, write_key_file
from gcs.cli import build_parser
from gcs.commands.run import load
from sim.rover import parse_args

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "gcs" / "data" / "fleet-sim.toml"


def _run_args(*argv):
    return build_parser().parse_args(["run", "--config", str(CONFIG), *argv])


def test_gcs_run_signs_with_the_secrets_key(fleet_secrets):
    key = load_key_file(fleet_secrets / DEFAULT_NAME, "test")
    cfg = load(_run_args("--secrets", str(fleet_secrets)))
    assert cfg.signing is not None and cfg.signing.key == key and cfg.signing.require
    assert load(_run_args("--insecure")).signing is None


def test_gcs_run_without_a_key_in_the_secrets_has_no_signing(fleet_secrets, tmp_path):
    d = tmp_path / "secrets"
    shutil.copytree(fleet_secrets, d)
    (d / DEFAULT_NAME).unlink()
    assert load(_run_args("--secrets", str(d))).signing is None


def test_sim_rover_signs_with_the_secrets_key(fleet_secrets, tmp_path):
    key = load_key_file(fleet_secrets / DEFAULT_NAME, "test")
    base = ["--fleet", "sec", "--sysid", "1", "--start=0,0,0"]
    cfg, _ = parse_args([*base, "--secrets", str(fleet_secrets), "--role", "sim"])
    assert cfg.signing_key == key
    cfg, _ = parse_args([*base, "--insecure"])
    assert cfg.signing_key is None
    other = write_key_file(tmp_path / "other.key")
    cfg, _ = parse_args([*base, "--secrets", str(fleet_secrets), "--role", "sim",
                         "--signing-key-file", str(tmp_path / "other.key")])
    assert cfg.signing_key == other != key
