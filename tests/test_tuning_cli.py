"""`gcs tune` command module: outputs, loadable gains, Table III-like table, bad arguments."""

from __future__ import annotations

import argparse
import json

import pytest

from gcs.control.gains import GAIN_NAMES, load_gains
from gcs.tuning import cli

TINY = ["--generations", "2", "--population", "4", "--horizon", "5", "--jitter", "0", "--no-progress"]


def test_tune_writes_gains_figure_and_table(tmp_path, capsys):
    out = tmp_path / "sub" / "tuned.toml"
    rc = cli.main(TINY + ["--criterion", "ise", "--seed", "2", "--out", str(out), "--compare", "1,2"])
    assert rc == 0
    g = load_gains(out)
    assert len(g.as_vector()) == len(GAIN_NAMES)
    text = out.read_text()
    assert 'criterion = "ise"' in text and "seed = 2" in text and "interrupted = 0" in text
    png = tmp_path / "sub" / "tuned_convergence.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    table = json.loads((tmp_path / "sub" / "tuned_table.json").read_text())
    assert table["criterion"] == "ise" and set(table["ours"]) == {"1", "2"} and set(table["paper"]) == {"30", "50", "80"}
    assert table["ours"]["2"]["gains"] == pytest.approx({k: float(getattr(g, k)) for k in GAIN_NAMES})
    assert table["ours"]["2"]["J"] <= table["ours"]["1"]["J"]
    md = (tmp_path / "sub" / "tuned_table.md").read_text()
    assert md.startswith("| factor | ours, 1 gen. | ours, 2 gen. | paper, 30 gen.") and "K_ddelta" in md
    assert "best ISE J" in capsys.readouterr().out


def test_same_command_same_gains(tmp_path):
    a, b = tmp_path / "a.toml", tmp_path / "b.toml"
    assert cli.main(TINY + ["--seed", "5", "--out", str(a)]) == 0
    assert cli.main(TINY + ["--seed", "5", "--out", str(b)]) == 0
    assert a.read_text().split("[gains]")[1] == b.read_text().split("[gains]")[1]


@pytest.mark.parametrize(
    "args, message",
    [
        (["--generations", "0"], "expected a positive integer"),
        (["--population", "2"], "population must be at least 4"),
        (["--criterion", "mse"], "invalid choice: 'mse'"),
        (["--compare", "30,x"], "expected a positive integer, got 'x'"),
        (["--seed", "-1"], "seed must be in"),
        (["--horizon", "0"], "horizon must be in"),
        ([], "the following arguments are required: --out"),
    ],
)
def test_bad_arguments_exit_2_with_a_message(tmp_path, capsys, args, message):
    argv = args + ["--out", str(tmp_path / "t.toml")] if args else []
    with pytest.raises(SystemExit) as e:
        cli.main(argv)
    assert e.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "t.toml").exists()


def test_register_adds_the_tune_subcommand():
    p = argparse.ArgumentParser(prog="gcs")
    cli.register(p.add_subparsers(dest="command"))
    args = p.parse_args(["tune", "--out", "x.toml", "--compare", "80,30,50"])
    assert args.func is cli.run_command and args.compare == (30, 50, 80) and args.generations == 50


def test_set_option_chooses_the_general_or_the_paper_arc_training_set():
    p = argparse.ArgumentParser(prog="gcs")
    cli.register(p.add_subparsers(dest="command"))
    general = cli.chosen_cases(p.parse_args(["tune", "--out", "x.toml"]))
    assert len(general.cases) == 6 and general.duration_s == 16.0 and general.moving_start
    assert {len(c.scenario.robots) for c in general.cases} >= {3, 7}
    twice = cli.chosen_cases(p.parse_args(["tune", "--out", "x.toml", "--jitter", "2", "--horizon", "5"]))
    assert len(twice.cases) == 12 and twice.duration_s == 5.0
    paper = cli.chosen_cases(p.parse_args(["tune", "--set", "paper-arc", "--out", "x.toml"]))
    assert [c.label for c in paper.cases] == ["paper", "paper#1.0", "paper#1.1", "arc", "arc#1.0", "arc#1.1"]
    assert paper.duration_s == 120.0 and not paper.moving_start
