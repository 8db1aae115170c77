"""Shared helpers for the process-level tests: waiting on a condition with a
deadline (never a fixed sleep for an outcome). Free loopback ports come from
``fleetbase.ports.free_port``."""

from __future__ import annotations

import time
from pathlib import Path

#: the one place the tests that are not about security turn the Zenoh security off (loudly):
#: append INSECURE to a process's command line, INSECURE_TOML to a `gcs run` config
INSECURE = ["--insecure"]
INSECURE_TOML = "\n[security]\ninsecure = true\n"
#: the secure fleets of tests/conftest.py's session fixture ``fleet_secrets`` and their rover hosts:
#: ``sim`` serves sysids 1-3 of every fleet of SECURE_FLEETS, ``rover-2`` only rover 2 of SECURE_FLEET
SECURE_FLEET = "sec"
SECURE_FLEETS = (SECURE_FLEET, "ta")
SECURE_HOSTS = {"sim": {f: (1, 2, 3) for f in SECURE_FLEETS}, "rover-2": {SECURE_FLEET: (2,)}}


def secure_toml(secrets, role: str = "gcs") -> str:
    """The [security] table of a `gcs run` config using ``role``'s credentials (None: INSECURE_TOML)."""
    return INSECURE_TOML if secrets is None else f'\n[security]\nsecrets_dir = "{secrets}"\nrole = "{role}"\n'


def secure_args(secrets, role: str) -> list[str]:
    """The command-line flags of a process using ``role``'s credentials in ``secrets`` (None: INSECURE)."""
    return INSECURE if secrets is None else ["--secrets", str(secrets), "--role", role]


def wait_for(pred, timeout_s: float, what: str, poll_s: float = 0.01):
    """Return pred()'s first truthy value; AssertionError naming `what` after timeout_s."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        got = pred()
        if got:
            return got
        time.sleep(poll_s)  # polling interval, not a wait for an outcome
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


class Processes:
    """The child processes of one test, each logging to ``log_dir/NAME.log``; every one is stopped
    (gcs.commands.demo.stop_process: SIGINT, then kill) when ``stack`` closes."""

    def __init__(self, stack, log_dir, cwd) -> None:
        self.stack, self.log_dir, self.cwd = stack, log_dir, cwd

    def start(self, name: str, cmd, **kw):
        import subprocess

        from gcs.commands.demo import stop_process

        log = self.stack.enter_context(open(self.log_dir / f"{name}.log", "w"))
        p = subprocess.Popen(cmd, cwd=self.cwd, stderr=log, stdout=kw.pop("stdout", log), **kw)
        self.stack.callback(stop_process, p)
        return p

    def log(self, name: str) -> str:
        return (self.log_dir / f"{name}.log").read_text()

    def router(self, endpoint: str, secrets=None):
        """A Zenoh router (python -m gcs.io.router) listening on ``endpoint``, once it says it is ready;
        secure with the secrets directory ``secrets`` (then ``endpoint`` is tls/...), else --insecure."""
        import subprocess
        import sys

        p = self.start("router", [sys.executable, "-m", "gcs.io.router", "--listen", endpoint,
                                  *secure_args(secrets, "router")], stdout=subprocess.PIPE, text=True)
        line = p.stdout.readline()
        assert "ready" in line, f"router on {endpoint}: {line!r}, {self.log('router')}"
        return p


# ------------------------------------------------------------ listening sockets (/proc)

def listening_sockets(pids: set[int]) -> list[tuple[int, str, str]]:
    """(pid, proto, local address) of every listening TCP and every bound UDP socket of ``pids``."""
    inode_pid = {}
    for pid in pids:
        fd_dir = Path(f"/proc/{pid}/fd")
        try:
            for fd in fd_dir.iterdir():
                target = fd.readlink().as_posix() if fd.is_symlink() else ""
                if target.startswith("socket:["):
                    inode_pid[target[8:-1]] = pid
        except (FileNotFoundError, PermissionError):
            continue
    out = []
    for proto in ("tcp", "tcp6", "udp", "udp6"):
        for line in Path(f"/proc/net/{proto}").read_text().splitlines()[1:]:
            f = line.split()
            local, state, inode = f[1], f[3], f[9]
            if inode in inode_pid and (proto.startswith("udp") or state == "0A"):
                out.append((inode_pid[inode], proto, _socket_addr(local)))
    return out


def _socket_addr(hex_addr: str) -> str:
    import ipaddress

    host, port = hex_addr.split(":")
    raw = bytes.fromhex(host)
    if len(raw) == 4:
        ip = ipaddress.IPv4Address(raw[::-1])
    else:  # /proc stores IPv6 as four little-endian 32-bit words
        ip = ipaddress.IPv6Address(b"".join(raw[i:i + 4][::-1] for i in range(0, 16, 4)))
        ip = ip.ipv4_mapped or ip
    return f"{ip}:{int(port, 16)}"


def process_tree(root: int) -> set[int]:
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        children.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    out, todo = set(), [root]
    while todo:
        p = todo.pop()
        out.add(p)
        todo += children.get(p, [])
    return out


def not_loopback(socks) -> list:
    return [s for s in socks if not (s[2].startswith("127.") or s[2].startswith("::1:"))]
