"""The Zenoh security policy without a network: `gcs secrets init`, the session policy's refusals,
the router's access-control table, and the secure default of the command lines (exit 2, one line)."""

from __future__ import annotations

import json
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from fleetbase.zenoh_security import SecurityError, ZenohSecurity, access_control, load_role, session_security
from fleetbase.zenoh_session import check_endpoints, endpoint_host, zenoh_config
from gcs.io.secrets import init_secrets, parse_sysids, rover_hosts
from fleetbase.errors import UserError

ROOT = Path(__file__).resolve().parents[1]
GCS = [sys.executable, "-c", "import sys; from gcs.cli import main; sys.exit(main(sys.argv[1:]))"]


def test_secrets_init_writes_private_files_and_refuses_to_overwrite(fleet_secrets):
    d = fleet_secrets
    assert stat.S_IMODE(d.stat().st_mode) == 0o700
    files = sorted(p.name for p in d.iterdir())
    for role in ("router", "gcs", "operator", "watcher", "sim", "rover-2"):
        assert {f"{role}.crt", f"{role}.key", f"{role}.password"} <= set(files)
    assert all(stat.S_IMODE(p.stat().st_mode) == 0o600 for p in d.iterdir())
    key = (d / "mavlink-signing.key").read_text()
    assert len(key) == 65 and key.endswith("\n") and bytes.fromhex(key.strip())  # 32 bytes as 64 hex, one line
    users = dict(line.split(":", 1) for line in (d / "router-users.txt").read_text().splitlines())
    assert users["gcs"] == (d / "gcs.password").read_text().strip() and len(users) == 6
    with pytest.raises(UserError, match="refusing to overwrite"):
        init_secrets(d, "sec", {"sim": (1,)})


def test_certificates_chain_to_the_ca_with_the_role_as_common_name(fleet_secrets):
    from cryptography import x509
    from cryptography.hazmat.primitives.asymmetric import ec

    ca = x509.load_pem_x509_certificate((fleet_secrets / "ca.crt").read_bytes())
    gcs = x509.load_pem_x509_certificate((fleet_secrets / "gcs.crt").read_bytes())
    assert gcs.subject.get_attributes_for_oid(x509.NameOID.COMMON_NAME)[0].value == "gcs"
    ca.public_key().verify(gcs.signature, gcs.tbs_certificate_bytes, ec.ECDSA(gcs.signature_hash_algorithm))
    router = x509.load_pem_x509_certificate((fleet_secrets / "router.crt").read_bytes())
    sans = router.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "localhost" in sans.get_values_for_type(x509.DNSName)


def test_rover_hosts_and_sysid_lists():
    assert parse_sysids("1-3,5", "x") == (1, 2, 3, 5)
    assert rover_hosts("1-2", ["sim=3-4"]) == {"rover-1": (1,), "rover-2": (2,), "sim": (3, 4)}
    for bad in ("0", "1-300", "a"):
        with pytest.raises(UserError, match="sysids"):
            parse_sysids(bad, "--rovers")
    with pytest.raises(UserError, match="NAME=SYSIDS"):
        rover_hosts(None, ["gcs=1"])  # a fixed role's name


def test_acl_default_deny_and_a_rover_host_only_speaks_for_its_sysids():
    acl = access_control("f", {"r2": (2,)})
    assert acl["default_permission"] == "deny" and acl["enabled"]
    rules = {r["id"]: r for r in acl["rules"]}
    subj = {s["id"]: s for s in acl["subjects"]}
    assert subj["subject-r2"] == {"id": "subject-r2", "cert_common_names": ["r2"], "usernames": ["r2"]}
    r2 = [rules[i] for p in acl["policies"] if p["subjects"] == ["subject-r2"] for i in p["rules"]]
    puts = {k for r in r2 if "put" in r["messages"] and r["flows"] == ["ingress"] for k in r["key_exprs"]}
    assert puts == {"fleet/f/rover/2/mavlink/up", "fleet/f/host/r2/mavlink/up"}  # its own keys only
    watcher = [rules[i] for p in acl["policies"] if p["subjects"] == ["subject-watcher"] for i in p["rules"]]
    assert not any(set(r["messages"]) & {"put", "delete"} and r["flows"] == ["ingress"] for r in watcher)
    assert not any("query" in r["messages"] and "fleet/f/cmd" in r["key_exprs"] for r in watcher)
    assert all(r["permission"] == "allow" for r in acl["rules"])


def test_router_config_parses_as_a_zenoh_config(fleet_secrets):
    import zenoh

    c = zenoh.Config.from_file(str(fleet_secrets / "router.json5"))
    assert json.loads(c.get_json("access_control/default_permission")) == "deny"
    assert json.loads(c.get_json("transport/link/tls/enable_mtls")) is True
    zenoh.Config.from_file(str(ROOT / "deploy/router-secure.json5"))  # the commented template too


@pytest.mark.parametrize("ep", ["tcp/0.0.0.0:7447", "tcp/[::]:7447", "tls/[::]:0", "tcp/:7447"])
def test_a_wildcard_listen_is_refused_unless_allowed(ep, caplog):
    with pytest.raises(SecurityError, match="wildcard"):
        check_endpoints([ep], [], ZenohSecurity.plain())
    check_endpoints([ep] if ep.startswith("tcp") else [], [], ZenohSecurity.plain(allow_wildcard_listen=True))
    assert endpoint_host("tcp/[::1]:7447") == ("tcp", "[::1]")


def test_a_secure_session_takes_tls_endpoints_only_and_sets_tls_and_auth(fleet_secrets):
    sec = load_role(fleet_secrets, "watcher")
    with pytest.raises(SecurityError, match="not TLS"):
        zenoh_config("client", ["tcp/127.0.0.1:7447"], (), sec)
    c = zenoh_config("client", ["tls/127.0.0.1:7447"], (), sec)
    assert json.loads(c.get_json("transport/auth/usrpwd/user")) == "watcher"
    assert json.loads(c.get_json("transport/link/tls/connect_certificate")).endswith("watcher.crt")
    assert json.loads(c.get_json("listen/endpoints")) == []   # a peer would otherwise listen on tcp/[::]:0
    assert json.loads(zenoh_config("peer").get_json("listen/endpoints")) == []


def test_policy_needs_secrets_or_an_explicit_insecure(fleet_secrets, caplog):
    with pytest.raises(SecurityError, match="gcs secrets init"):
        session_security(None, None, False, who="x")
    with pytest.raises(SecurityError, match="no certificate for role 'nobody'"):
        session_security(fleet_secrets, "nobody", False, who="x")
    with pytest.raises(SecurityError, match="contradicts"):
        session_security(fleet_secrets, "gcs", True, who="x")
    with caplog.at_level("WARNING"):
        assert session_security(None, None, True, who="policy-test").insecure
    assert "INSECURE" in caplog.text


@pytest.mark.parametrize("cmd", [["router"], ["status", "--once"], ["map", "watch", "--fleet", "f", "--once"],
                                 ["bridge", "--mavlink", "udpin:127.0.0.1:0", "--fleet", "f", "--sysid", "1"]])
def test_commands_refuse_to_start_without_credentials(cmd, capsys):
    from gcs.cli import main

    assert main(cmd) == 2  # in-process: the refusal comes before any session, socket or signal handler
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "no Zenoh credentials" in lines[0] and "gcs secrets init" in lines[0]


def test_gcs_run_and_sim_rover_refuse_to_start_without_credentials(tmp_path, capsys):
    from gcs.cli import main

    cfg = tmp_path / "f.toml"
    cfg.write_text((ROOT / "deploy/fleet-sim.toml").read_text().replace('scenario = "scenarios/',
                                                                       f'scenario = "{ROOT}/deploy/scenarios/'))
    assert main(["run", "--config", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert "no Zenoh credentials" in err and str(cfg) in err
    r = subprocess.run([sys.executable, "-m", "sim.rover", "--fleet", "f", "--sysid", "1"], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "no Zenoh credentials" in r.stderr


def test_a_rover_host_credential_names_the_sysids_it_serves(fleet_secrets, capsys):
    from fleetbase.zenoh_security import check_rover_host
    from gcs.cli import main

    check_rover_host(load_role(fleet_secrets, "sim"), "sec", (1, 2, 3))
    check_rover_host(load_role(fleet_secrets, "sim"), "ta", (1, 2, 3))
    with pytest.raises(SecurityError, match=r"serves sysids \[2\] of fleet 'sec', not \[1\]"):
        check_rover_host(load_role(fleet_secrets, "rover-2"), "sec", (1, 2))
    with pytest.raises(SecurityError, match="not a rover host"):
        check_rover_host(load_role(fleet_secrets, "gcs"), "sec", (1,))
    check_rover_host(load_role(fleet_secrets, "sim"), "sec", (1, 2, 3), host="sim")  # host links: host = role
    with pytest.raises(SecurityError, match="--host 'other' with role 'sim'"):
        check_rover_host(load_role(fleet_secrets, "sim"), "sec", (1, 2, 3), host="other")
    assert main(["bridge", "--mavlink", "udpin:127.0.0.1:0", "--fleet", "sec", "--sysid", "3",
                 "--secrets", str(fleet_secrets), "--role", "rover-2"]) == 2
    assert "serves sysids [2]" in capsys.readouterr().err


def test_gcs_secrets_init_command(tmp_path, capsys):
    from gcs.cli import main

    d = tmp_path / "s"
    assert main(["secrets", "init", str(d), "--fleet", "f", "--rover-hosts", "sim=1-3", "--rovers", "4"]) == 0
    assert json.loads((d / "roles.json").read_text())["rover_hosts"] == {"rover-4": [4], "sim": [1, 2, 3]}
    assert main(["secrets", "init", str(d)]) == 2 and "--force" in capsys.readouterr().err
    assert main(["secrets", "init", str(d), "--force", "--fleet", "bad name"]) == 2
