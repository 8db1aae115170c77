"""Signing keys at the edges: the fleet config's [signing], `python -m sim.rover
--signing-key-file`, `gcs signing setup` (against a simulated rover, which then requires signing),
and a missing or malformed key file: one line naming the file, exit code 2."""

from __future__ import annotations

import os
import socket
import stat
import sys
from pathlib import Path

import pytest

from fleetbase.ports import free_port
from fleetbase.signing_key import SigningKeyError, load_key_file, write_key_file
from gcs.cli import main as gcs_main
from gcs.commands.demo import SCENARIO
from gcs.io.config import load_config
from tests.helpers import Processes, wait_for

ROOT = Path(__file__).resolve().parents[1]


def _config(tmp: Path, key_line: str | None, require: bool = True) -> Path:
    sign = ""
    if key_line is not None:
        (tmp / "keys").mkdir(exist_ok=True)
        (tmp / "keys" / "fleet.key").write_text(key_line)
        sign = f'[signing]\nkey_file = "keys/fleet.key"\nrequire = {str(require).lower()}\n'
    cfg = tmp / "fleet.toml"
    cfg.write_text(f'[fleet]\nname = "t"\nscenario = "{SCENARIO}"\n{sign}'
                   + "".join(f'[[rovers]]\nrole = "{r}"\nurl = "udp://127.0.0.1:{14550 + i}"\nsysid = {i + 1}\n'
                             for i, r in enumerate(("leader", "right", "left"))))
    return cfg


def test_config_signing_table_reads_the_key_relative_to_the_config(tmp_path):
    cfg = load_config(_config(tmp_path, "0f" * 32 + "\n", require=False))
    assert cfg.signing.key == bytes([0x0F]) * 32 and cfg.signing.require is False
    assert cfg.signing.key_file == tmp_path / "keys" / "fleet.key"
    assert load_config(_config(tmp_path, None)).signing is None


@pytest.mark.parametrize("text, why", [(None, "no such file"), ("abc\n", "expected 64 hex digits"),
                                       ("zz" * 32, "not hex"), ("00" * 32, "all-zero")])
def test_a_missing_or_malformed_key_file_is_one_line_naming_it_exit_2(tmp_path, capsys, text, why):
    cfg = _config(tmp_path, "0f" * 32)
    key = tmp_path / "keys" / "fleet.key"
    if text is None:
        key.unlink()
    else:
        key.write_text(text)
    assert gcs_main(["run", "--config", str(cfg)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(key) in err and why in err and "signing.key_file" in err, err
    with pytest.raises(SystemExit) as e:
        from sim.rover import parse_args
        parse_args(["--fleet", "t", "--sysid", "1", "--signing-key-file", str(key)])
    assert e.value.code == 2 and str(key) in capsys.readouterr().err
    assert gcs_main(["signing", "setup", "--url", "tcp://127.0.0.1:1", "--sysid", "1", "--key-file", str(key)]) == 2


def test_key_files_are_written_0600_and_read_back(tmp_path):
    key = write_key_file(tmp_path / "k")
    assert load_key_file(tmp_path / "k") == key and stat.S_IMODE(os.stat(tmp_path / "k").st_mode) == 0o600
    (tmp_path / "two").write_text("ab" * 32 + "\n" + "ab" * 32 + "\n")
    with pytest.raises(SigningKeyError, match="one line"):
        load_key_file(tmp_path / "two")


@pytest.mark.integration
def test_gcs_signing_setup_puts_the_key_on_a_sim_rover_which_then_requires_it(tmp_path, capsys):
    key_file = tmp_path / "mavlink-signing.key"
    write_key_file(key_file)
    port = free_port(socket.SOCK_DGRAM)
    from contextlib import ExitStack

    from gcs.commands.demo import stop_process

    with ExitStack() as stack:
        procs = Processes(stack, tmp_path, ROOT)
        sim = procs.start("sim", [sys.executable, "-m", "sim.rover", "--fleet", "t", "--sysid", "4", "--no-zenoh",
                                  "--mavlink", f"udpin:127.0.0.1:{port}"])
        wait_for(lambda: " up: " in procs.log("sim"), 20.0, "sim rover up")
        rc = gcs_main(["signing", "setup", "--url", f"udp://127.0.0.1:{port}", "--sysid", "4",
                       "--key-file", str(key_file), "--timeout-s", "20"])  # in this process: no second start-up
        out = capsys.readouterr()
        assert rc == 0 and "signing key set" in out.out, (out.out, out.err)
        # from now on an unsigned ARM is dropped; the rover signs what it sends (to its last peer: us)
        from protocols.codec import Heartbeat, MavCodec, Signing

        signed = MavCodec(system_id=255, component_id=190, datagrams=True, signing=Signing(load_key_file(key_file)))
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.settimeout(0.2)
            s.sendto(MavCodec(system_id=255, component_id=190).arm(target_system=4), ("127.0.0.1", port))
            hbs: list = []

            def heard():
                try:
                    hbs.extend(e for e in signed.feed(s.recv(65535)) if isinstance(e, Heartbeat))
                except socket.timeout:
                    pass
                return len(hbs) >= 1

            wait_for(heard, 10.0, "a signed heartbeat of the rover, after the unsigned ARM")
        assert not any(h.armed for h in hbs) and signed.counters.unsigned == 0
        stop_process(sim)
        log = procs.log("sim")
    import ast
    import re

    c = ast.literal_eval(re.search(r"link counters (\{.*\})", log).group(1))["shared"]
    assert c["unsigned"] >= 1 and c["events"] >= 2, c
