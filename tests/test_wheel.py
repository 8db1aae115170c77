"""The built wheel works outside the checkout: build it (uv build; pip wheel without uv) from a copy of
the source tree (so the checkout gets no build/ or egg-info), install it with its dependencies into a
fresh venv in a temporary directory, and from an empty directory run `gcs simulate` with its default scenario,
`gcs tune --generations 2` and a short `gcs demo` (router, sim rovers and GCS as processes)."""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest

from tests.helpers import listening_sockets, not_loopback, process_tree

ROOT = Path(__file__).resolve().parents[1]
# its own xdist group (tests/conftest.py), not the serial "fleets" one: nothing here waits on a wall-clock
# deadline (the short demo is judged by its exit status, its sockets and its files), so it runs beside them
pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.xdist_group("wheel")]

SKIP = (".venv", ".git", "build", "dist", "out", "__pycache__", "*.egg-info", ".pytest_cache", ".hypothesis")


def _run(cmd, cwd, timeout_s=900, env=None):
    r = subprocess.run([str(c) for c in cmd], cwd=cwd, capture_output=True, text=True, timeout=timeout_s, env=env)
    assert r.returncode == 0, f"{cmd}: exit {r.returncode}\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    return r


def _clean_env() -> dict[str, str]:
    """No PYTHONPATH and no active venv: only the fresh venv's site-packages can provide gcs."""
    return {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME")}


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    base = tmp_path_factory.mktemp("wheel")
    src, dist, venv = base / "src", base / "dist", base / "venv"
    shutil.copytree(ROOT, src, symlinks=True, ignore=shutil.ignore_patterns(*SKIP))
    py = venv / "bin" / "python"
    if importlib.util.find_spec("uv") is not None:
        # uv (a test dependency; `make venv` installs with it): the same wheel and the same fresh venv,
        # its dependencies from uv's cache of the bootstrap instead of ~100 s of downloads by pip
        uv = [sys.executable, "-m", "uv"]
        _run([*uv, "build", "--wheel", "--quiet", "--out-dir", dist, src], cwd=base)
        (wheel,) = dist.glob("fleet_gcs-*.whl")
        _run([sys.executable, "-m", "venv", "--without-pip", venv], cwd=base)
        _run([*uv, "pip", "install", "--quiet", "--python", py, wheel], cwd=base, timeout_s=1500, env=_clean_env())
    else:
        _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", "-w", dist, src], cwd=base)
        (wheel,) = dist.glob("fleet_gcs-*.whl")
        _run([sys.executable, "-m", "venv", venv], cwd=base)
        _run([py, "-m", "pip", "install", "--quiet", wheel], cwd=base, timeout_s=1500, env=_clean_env())
    empty = base / "empty"
    empty.mkdir()
    return {"wheel": wheel, "py": py, "gcs": venv / "bin" / "gcs", "cwd": empty, "venv": venv}


def test_wheel_carries_the_package_data(installed):
    files = set(zipfile.ZipFile(installed["wheel"]).namelist())
    for f in ("gcs/control/rules/leader.toml", "gcs/control/rules/follower.toml",
              "gcs/control/rules/follower_table.npz", "gcs/data/__init__.py",
              "gcs/data/scenarios/paper.toml", "gcs/data/scenarios/arc.toml", "gcs/data/scenarios/quadrants.toml",
              "gcs/data/scenarios/map_small.toml", "gcs/data/gains/fleet.toml", "gcs/data/gains/tuned.toml",
              "gcs/data/fleet-sim.toml", "gcs/data/fleet-sim-map.toml", "gcs/data/fleet-ardupilot.toml",
              "protocols/mavlink/fleet.xml", "sim/rover.py"):
        assert f in files, f
    assert not any(f.startswith(("tests/", "deploy/", "bench/")) for f in files)


def test_installed_gcs_is_the_wheels_not_the_checkout(installed):
    r = _run([installed["py"], "-c", "import gcs, gcs.data; print(gcs.__file__); print(gcs.data.scenario_path('paper'))"],
             cwd=installed["cwd"], env=_clean_env())
    mod, paper = r.stdout.split()
    assert Path(mod).is_relative_to(installed["venv"]) and Path(paper).is_relative_to(installed["venv"])
    assert not Path(mod).is_relative_to(ROOT)
    _run([installed["gcs"], "status", "--help"], cwd=installed["cwd"], env=_clean_env())


def test_simulate_default_scenario_from_an_empty_directory(installed):
    cwd = installed["cwd"] / "sim"
    cwd.mkdir()
    r = _run([installed["gcs"], "simulate", "--out", "o"], cwd=cwd, env=_clean_env())
    m = json.loads((cwd / "o" / "metrics.json").read_text())
    assert m["controller"] == "fuzzy" and set(m["followers"]) == {"right", "left"}
    assert Path(m["scenario"]).is_relative_to(installed["venv"]) and m["scenario"].endswith("paper.toml")
    assert m["leader"]["settling_time_s"] is not None and "baseline" in m
    for f in m["followers"].values():
        assert 0 < f["formation_rms"] <= f["formation_max"]
    for png in ("trajectories", "velocities", "surface_leader", "surface_follower_delta", "surface_follower_speed"):
        assert (cwd / "o" / f"{png}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "scenario " in r.stdout and "wrote o/metrics.json" in r.stdout


def test_tune_two_generations_from_an_empty_directory(installed):
    cwd = installed["cwd"] / "tune"
    cwd.mkdir()
    r = _run([installed["gcs"], "tune", "--set", "paper-arc", "--generations", "2", "--population", "4",
              "--jitter", "0",
              "--horizon", "30", "--no-progress", "--out", "g.toml"], cwd=cwd, env=_clean_env())
    assert "after 2 generations" in r.stdout
    assert (cwd / "g_convergence.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    check = _run([installed["py"], "-c", "import sys, tomllib; from gcs.control.gains import load_gains; "
                  "g = load_gains(sys.argv[1]); m = tomllib.load(open(sys.argv[1], 'rb'))['meta']; "
                  "print(m['generations'], m['population'], m['training_cases'], g.as_vector().size)", "g.toml"],
                 cwd=cwd, env=_clean_env())
    gens, pop, *cases, n = check.stdout.split()
    assert (gens, pop, n) == ("2", "4", "10") and " ".join(cases) == "paper, arc"


def test_demo_from_an_empty_directory(installed):
    """The demo as a user runs it: secure by default (TLS, auth, ACL, signing), every socket of its
    processes on loopback (read from /proc while it runs), results written."""
    cwd = installed["cwd"] / "demo"
    cwd.mkdir()
    cmd = [installed["gcs"], "demo", "--out", "d", "--duration-s", "40", "--time-factor", "20"]
    p = subprocess.Popen([str(c) for c in cmd], cwd=cwd, env=_clean_env(), stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    seen: set = set()
    try:
        deadline = time.monotonic() + 600
        while p.poll() is None and time.monotonic() < deadline:
            seen |= {(proto, addr) for _, proto, addr in listening_sockets(process_tree(p.pid))}
            time.sleep(0.2)
        out, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, f"{cmd}: exit {p.returncode}\n{out[-3000:]}\n{err[-3000:]}"
    assert "TLS + auth + ACL + MAVLink signing" in out
    assert any(proto == "tcp" for proto, _ in seen), seen  # the router's listener was seen: the check can see
    assert not_loopback([(0, proto, addr) for proto, addr in seen]) == [], seen
    wire = json.loads((cwd / "d" / "metrics.json").read_text())
    assert wire["over_the_wire"]["ticks"] > 0 and set(wire["followers"]) == {"right", "left"}
    assert (cwd / "d" / "inprocess" / "metrics.json").is_file()
    assert "formation RMS, over the wire vs in-process" in out
