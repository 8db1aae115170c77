"""One CLI: every entry point is a `gcs` subcommand with --help; the new ones (router, heldout,
explore-cases; status in test_cli_status.py) each run for real; the `python -m` forms remain; bundled
data (gcs.data) resolves by name or path, in the package and through the deploy/ symlinks."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from gcs.cli import COMMANDS, build_parser, main

ROOT = Path(__file__).resolve().parents[1]
GCS = [sys.executable, "-c", "import sys; from gcs.cli import main; sys.exit(main(sys.argv[1:]))"]
SUBCOMMANDS = ("simulate", "demo", "explore", "explore-cases", "tune", "heldout", "run", "status", "map", "map watch",
               "router", "bridge", "secrets", "secrets init", "ctl", "signing", "signing setup", "web")


def _gcs(*args, cwd=ROOT, timeout=300):
    return subprocess.run([*GCS, *args], capture_output=True, text=True, cwd=cwd, timeout=timeout)


def test_every_command_module_is_listed_once():
    assert len(set(COMMANDS)) == len(COMMANDS)
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    assert set(sub.choices) == {c.split()[0] for c in SUBCOMMANDS}


@pytest.mark.parametrize("cmd", SUBCOMMANDS)
def test_help(cmd, capsys):
    with pytest.raises(SystemExit) as e:
        main([*cmd.split(), "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: gcs {cmd}") and "--help" in out


@pytest.mark.parametrize("module,prog", [("gcs.io.router", "python -m gcs.io.router"),
                                         ("gcs.lab.heldout", "gcs heldout"),
                                         ("gcs.lab.explore_cases", "gcs explore-cases")])
def test_python_m_forms_remain(module, prog):
    r = subprocess.run([sys.executable, "-m", module, "--help"], capture_output=True, text=True, cwd=ROOT,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith(f"usage: {prog}")


# ---------------------------------------------------------------- router


@pytest.mark.parametrize("argv", [["gcs", "router"], [sys.executable, "-m", "gcs.io.router"]])
def test_router_bad_endpoint_exit_2(argv):
    cmd = GCS + ["router"] if argv[0] == "gcs" else argv
    r = subprocess.run([*cmd, "--listen", "127.0.0.1:7447"], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert r.returncode == 2 and "must look like tcp/HOST:PORT" in r.stderr and "Traceback" not in r.stderr


# (a real `gcs router` carries status samples in tests/test_cli_status.py)


# ---------------------------------------------------------------- heldout


def test_heldout_runs_the_cases_and_writes_json(tmp_path, monkeypatch, capsys):
    """A real `gcs heldout` on one short held-out case (the full set takes minutes): the table and the JSON
    carry one row per gains file, bundled names and paths alike, equal to gcs.lab.heldout.evaluate."""
    import gcs.tuning.sets as sets
    from gcs.control.gains import load_gains
    from gcs.data import gains_path
    from gcs.lab.fitness import case_set
    from gcs.lab.heldout import evaluate

    def small():
        return [case_set(sets.load(["paper"]), 9001, 1, 30.0, include_file_starts=False)]

    monkeypatch.setattr(sets, "heldout_cases", small)
    own = tmp_path / "mine.toml"
    own.write_text(gains_path("paper50").read_text())
    out = tmp_path / "o" / "h.json"
    assert main(["heldout", "fleet", str(own), "--criterion", "iae", "--json", str(out)]) == 0
    txt = capsys.readouterr().out
    assert "held-out cases: paper#9001.0" in txt and "| gains | J (IAE), mean |" in txt
    res = json.loads(out.read_text())
    names = [str(gains_path("fleet")), str(own)]
    assert list(res["summary"]) == names
    ref = evaluate({n: load_gains(n) for n in names}, "iae", small())
    for n in names:
        assert res["summary"][n]["J"] == pytest.approx(ref["summary"][n]["J"], rel=1e-12)
        assert f"| {n} | {ref['summary'][n]['J']:.4g} |" in txt


def test_heldout_unknown_name_and_bad_file_exit_2(tmp_path):
    r = _gcs("heldout", "nosuchgains")
    assert r.returncode == 2 and "no bundled gains named 'nosuchgains'" in r.stderr and "tuned" in r.stderr
    bad = tmp_path / "g.toml"
    bad.write_text("[gains]\nK_e = -1.0\n")
    r = _gcs("heldout", str(bad))
    assert r.returncode == 2 and str(bad) in r.stderr and "Traceback" not in r.stderr


# ---------------------------------------------------------------- explore-cases


def test_explore_cases_mined_one_world(tmp_path):
    r = _gcs("explore-cases", "mined", "--worlds", "1", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["worlds"] == 1 and out["worlds_completed"] == 1
    assert out["rock_contacts"] == out["mine_contacts"] == out["rover_contacts"] == 0
    assert out["mines_total"] >= out["mines_passed"] >= 0 and out["wall_s"] > 0


def test_explore_cases_bad_worlds_exit_2():
    r = _gcs("explore-cases", "mined", "--worlds", "0")
    assert r.returncode == 2 and "at least 1 world" in r.stderr


# ---------------------------------------------------------------- bundled data


def test_bundled_names_and_paths():
    from gcs.data import DataError, config_path, data_dir, gains_path, names, scenario_path

    assert {"paper", "arc", "quadrants", "map_small", "explore"} <= set(names("scenario"))
    assert {"fleet", "tuned", "paper50"} <= set(names("gains"))
    assert set(names("config")) == {"sim", "sim-map", "sim-explore", "ardupilot"}
    assert scenario_path("paper") == data_dir() / "scenarios" / "paper.toml"
    assert scenario_path("paper.toml") == scenario_path("paper")
    assert gains_path("tuned").is_file()
    assert config_path("sim") == config_path("fleet-sim") == data_dir() / "fleet-sim.toml"
    assert scenario_path("deploy/scenarios/none.toml") == Path("deploy/scenarios/none.toml")   # a path: as given
    with pytest.raises(DataError, match=r"no scenario file 'nope' and no bundled scenario named 'nope' "
                                        r"\(bundled: arc, "):
        scenario_path("nope")


def test_a_local_file_wins_over_the_bundled_name(tmp_path, monkeypatch):
    from gcs.data import scenario_path

    monkeypatch.chdir(tmp_path)
    (tmp_path / "paper.toml").write_text("x")
    assert scenario_path("paper.toml") == Path("paper.toml")
    assert scenario_path("paper").name == "paper.toml" and scenario_path("paper").parent.name == "scenarios"


def test_deploy_symlinks_point_into_the_package():
    from gcs.data import data_dir

    for rel in ("scenarios", "gains", "fleet-sim.toml", "fleet-sim-map.toml", "fleet-ardupilot.toml"):
        link = ROOT / "deploy" / rel
        assert link.is_symlink() and not Path(link.readlink()).is_absolute(), rel
        assert link.resolve() == (data_dir() / rel).resolve(), rel


@pytest.mark.parametrize("name", ["sim", "sim-map", "ardupilot"])
def test_fleet_configs_resolve_in_the_package_and_through_deploy(name):
    from gcs.data import config_path, data_dir
    from gcs.io.config import load_config

    inside = load_config(config_path(name))
    via = load_config(ROOT / "deploy" / f"fleet-{name}.toml")
    for cfg in (inside, via):
        assert Path(cfg.scenario).is_file() and Path(cfg.gains).is_file()
    assert Path(inside.scenario).resolve() == Path(via.scenario).resolve()
    assert Path(inside.scenario).resolve().parent == (data_dir() / "scenarios").resolve()
    assert Path(inside.gains).resolve() == Path(via.gains).resolve()


def test_run_config_takes_a_bundled_name_or_a_path(tmp_path):
    from gcs.data import config_path

    p = build_parser()
    assert p.parse_args(["run", "--config", "sim"]).config == config_path("sim")
    assert p.parse_args(["run", "--config", str(tmp_path / "f.toml")]).config == tmp_path / "f.toml"
    r = _gcs("run", "--config", "nosuch")
    assert r.returncode == 2 and "no bundled config named 'nosuch'" in r.stderr and "sim-map" in r.stderr
