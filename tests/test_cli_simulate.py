"""`gcs simulate` end to end: files written, metrics keys, and bad input -> exit 2."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _gcs(*args):
    return subprocess.run([sys.executable, "-m", "gcs.cli", *args], capture_output=True, text=True, cwd=ROOT,
                          timeout=300)


def test_simulate_writes_metrics_and_figures(tmp_path):
    # the paper run cut to 300 s of its 800 s: the leader settles at ~247 s, so every metric is a number
    paper = (ROOT / "deploy/scenarios/paper.toml").read_text()
    assert "duration_s = 800.0" in paper
    sc = tmp_path / "paper300.toml"
    sc.write_text(paper.replace("duration_s = 800.0", "duration_s = 300.0"))
    r = _gcs("simulate", "--scenario", str(sc), "--out", str(tmp_path),
             "--gains", "deploy/gains/fleet.toml")
    assert r.returncode == 0, r.stderr
    m = json.loads((tmp_path / "metrics.json").read_text())
    for k in ("cross_track_iae", "cross_track_itae", "settling_time_s"):
        assert isinstance(m["leader"][k], float)
    assert m["leader"]["settled"] is True
    assert set(m["followers"]) == {"right", "left"}
    for f in m["followers"].values():
        assert f["formation_rms"] >= 0 and f["formation_max"] >= f["formation_rms"]
    assert "baseline" in m and set(m["baseline"]["followers"]) == {"right", "left"}
    for png in ("trajectories", "velocities", "surface_leader", "surface_follower_delta", "surface_follower_speed"):
        data = (tmp_path / f"{png}.png").read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


@pytest.mark.parametrize(
    "body,needle",
    [
        ('[scenario]\nname="x"\nduration_s=10.0\ndt_s=0.1\nv_d=5.0\nbogus=1\n', "scenario.bogus"),
        ('[scenario]\nname="x"\nduration_s=10.0\ndt_s=0.1\nv_d=5.0\n[path]\nkind="line"\n[leader]\nstart=[0,0]\n',
         "leader.start"),
        ('[scenario]\nname="x"\nduration_s=10.0\ndt_s=0.1\nv_d=5.0\n[path]\nkind="spiral"\n[leader]\nstart=[0,0,0]\n',
         "path.kind"),
        ('[scenario]\nname="x"\nduration_s=10.0\ndt_s=0.1\nv_d=5.0\n[path]\nkind="line"\n[leader]\nstart=[0,0,0]\n'
         '[wrong]\na=1\n', "'wrong'"),
        ("this is not toml", "not valid TOML"),
    ],
)
def test_bad_scenario_exit_2_names_key_and_file(tmp_path, body, needle):
    f = tmp_path / "bad.toml"
    f.write_text(body)
    r = _gcs("simulate", "--scenario", str(f), "--out", str(tmp_path / "o"), "--no-figures")
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert needle in r.stderr and str(f) in r.stderr
    assert "Traceback" not in r.stderr


def test_bad_gains_exit_2(tmp_path):
    f = tmp_path / "g.toml"
    f.write_text("[gains]\nK_e = -1.0\n")
    r = _gcs("simulate", "--out", str(tmp_path / "o"), "--gains", str(f), "--no-figures")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "g.toml" in r.stderr


def test_bad_command_line_exit_2(tmp_path):
    r = _gcs("simulate", "--controller", "nope", "--out", str(tmp_path))
    assert r.returncode == 2 and "Traceback" not in r.stderr


def test_simulate_default_scenario_and_bundled_names_from_any_directory(tmp_path):
    """No --scenario: the bundled paper scenario; --scenario/--gains take bundled names; any working directory."""
    from gcs.data import gains_path, scenario_path

    r = _gcs_in(tmp_path, "simulate", "--out", "o1", "--controller", "baseline", "--no-figures")
    assert r.returncode == 0, r.stderr
    m = json.loads((tmp_path / "o1" / "metrics.json").read_text())
    assert m["scenario"] == str(scenario_path("paper")) and set(m["followers"]) == {"right", "left"}
    r = _gcs_in(tmp_path, "simulate", "--scenario", "arc", "--gains", "tuned", "--controller", "fuzzy",
                "--surface", "--out", "o2", "--no-figures")
    assert r.returncode == 0, r.stderr
    m = json.loads((tmp_path / "o2" / "metrics.json").read_text())
    assert m["scenario"] == str(scenario_path("arc")) and m["gains"] == str(gains_path("tuned"))
    r = _gcs_in(tmp_path, "simulate", "--scenario", "nosuch", "--out", "o3")
    assert r.returncode == 2 and "no bundled scenario named 'nosuch'" in r.stderr and "paper" in r.stderr


def _gcs_in(cwd, *args):
    return subprocess.run([sys.executable, "-c", "import sys; from gcs.cli import main; sys.exit(main(sys.argv[1:]))",
                           *args], capture_output=True, text=True, cwd=cwd, timeout=300)
