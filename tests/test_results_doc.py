"""bench/results.py: parsing the benches' JSON and rewriting only the generated part of docs/results.md.

No bench runs here: the jobs are given tiny fake outputs (a fake command printing a JSON line).
"""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def load_results():
    spec = importlib.util.spec_from_file_location("bench_results", ROOT / "bench" / "results.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["bench_results"] = mod
    spec.loader.exec_module(mod)
    return mod


R = load_results()

DOC = f"""# Results

Intro written by hand.

{R.BEGIN}

old generated text 12.34

{R.END}

## History

Measured at commit abc1234: 91 ms.
"""


def test_last_json_line_takes_the_last_object_line():
    out = 'workload: x\n{"a": 1}\nnot json {\n{"speedup": 2163.1, "steps": 10}\n\n'
    assert R.last_json_line(out) == {"speedup": 2163.1, "steps": 10}


def test_last_json_line_without_json_raises():
    with pytest.raises(R.ResultsError, match="no JSON"):
        R.last_json_line("| a | b |\n[1, 2]\n{broken\n")


def test_replace_generated_keeps_everything_outside_the_markers():
    new = R.replace_generated(DOC, "### Fuzzy\n\n| n | 1 |")
    head, rest = new.split(R.BEGIN)
    body, tail = rest.split(R.END)
    assert head == DOC.split(R.BEGIN)[0]
    assert tail == DOC.split(R.END)[1]
    assert "| n | 1 |" in body and "12.34" not in body
    assert "Measured at commit abc1234: 91 ms." in tail
    assert R.replace_generated(new, "### Fuzzy\n\n| n | 1 |") == new  # idempotent


@pytest.mark.parametrize("doc", ["no markers", f"{R.BEGIN}\nonly begin", f"{R.END}\n{R.BEGIN}\n",
                                 f"{R.BEGIN}\n{R.END}\n{R.BEGIN}\n{R.END}\n"])
def test_replace_generated_refuses_bad_markers(doc):
    with pytest.raises(R.ResultsError):
        R.replace_generated(doc, "x")


def test_render_key_values_flattens_nested_json():
    text = R.render_key_values({"speedup": 2163.14159, "tick": {"p99": 19.744}, "sizes": [1, 10]})
    lines = text.splitlines()
    assert lines[0] == "| quantity | value |"
    assert "| speedup | 2163 |" in lines
    assert "| tick.p99 | 19.74 |" in lines
    assert "| sizes | 1, 10 |" in lines


def test_render_fleet_scale_one_row_per_size_and_failures_listed():
    ok = {"rovers": 10, "sim_processes": 1, "achieved_rate_hz": 10.0, "late_ticks": 0, "setpoints_delivered": 1.0,
          "latency_p50_ms": 2.5, "latency_p99_ms": 10.68, "latency_max_ms": 66.98, "gcs_cpu_percent": 6.0,
          "sims_cpu_percent": 5.9, "router_cpu_percent": 0.8,
          "tick_ms_mean": {"inputs": 0.65, "control": 1.166, "encode": 0.119, "send": 0.206, "status": 0.089},
          "tick_ms_p99": {"total": 19.744}}
    text = R.render_fleet_scale({"results": [ok, {"rovers": 1000, "error": "bring-up timed out"}]})
    rows = [ln for ln in text.splitlines() if ln.startswith("| 10 |")]
    assert len(rows) == 1
    cells = [c.strip() for c in rows[0].strip("|").split("|")]
    assert cells[:8] == ["10", "1", "10", "0", "1", "2.5", "10.68", "66.98"]
    assert "19.74" in cells
    assert "1000 rovers: FAILED: bring-up timed out" in text


def test_render_explore_and_detour():
    m = {"coverage": 0.9512, "time_to_target_s": 1105.0, "rock_contacts": 0, "left_area": False, "mines_found": 6}
    text = R.render_explore(m)
    assert "| coverage | 0.9512 |" in text and "| left area | no |" in text and "| mines found | 6 |" in text
    d = R.render_detour({"repulsion_only": {"completed": 20, "mission_time_s": 73.0},
                         "ga_detour": {"completed": 20, "mission_time_s": 63.4}, "wall_s": 12.0})
    assert "| repulsion only | 20 |" in d and "| ga detour | 20 |" in d and "63.4" in d and "wall" not in d


def fake_job(name, payload, **kw):
    code = f"print('some text'); print({json.dumps(json.dumps(payload))})"
    return R.Job(name, f"Fake {name}", ("python", "-c", code), ("python", "-c", code), R.render_key_values, **kw)


def test_generate_runs_each_job_and_reports_a_failure(tmp_path):
    jobs = (fake_job("a", {"speedup": 12.5}),
            R.Job("bad", "Bad", ("python", "-c", "import sys; sys.exit('boom')"), None, R.render_key_values),
            fake_job("c", {"n": 3}))
    text, failed = R.generate(jobs, quick=False, scratch=tmp_path, commit="abc1234")
    assert failed == 1
    assert "| speedup | 12.5 |" in text and "| n | 3 |" in text
    assert "FAILED: exit code 1: boom" in text
    assert text.count("commit abc1234") == 4  # the header and each of the three sections
    quick, failed = R.generate(jobs, quick=True, scratch=tmp_path, commit="abc1234")
    assert failed == 0 and "skipped in --quick" in quick and "NOT the measured results" in quick


def test_main_rewrites_only_the_generated_part(tmp_path, monkeypatch):
    doc = tmp_path / "results.md"
    doc.write_text(DOC)
    monkeypatch.setattr(R, "JOBS", (fake_job("a", {"speedup": 12.5}), fake_job("b", {"x": {"y": 0.5}})))
    assert R.main(["--doc", str(doc), "--only", "b"]) == 0
    text = doc.read_text()
    assert "| x.y | 0.5 |" in text and "speedup" not in text and "12.34" not in text
    assert text.startswith("# Results\n\nIntro written by hand.\n") and text.endswith("91 ms.\n")
    with pytest.raises(SystemExit):
        R.main(["--doc", str(doc), "--only", "nope"])


def test_the_real_document_has_the_markers_and_names_the_command():
    text = (ROOT / "docs" / "results.md").read_text()
    R.replace_generated(text, "")
    assert "make results" in text


def test_shown_names_the_scratch_dir_without_quotes():
    cmd = R.shown(("gcs", "explore", "--scenario", "deploy/scenarios/map_small.toml", "--out", "{out}"), "small")
    assert cmd == "gcs explore --scenario deploy/scenarios/map_small.toml --out out/results/small"


def test_keep_markdown_appends_the_commands_own_table_and_sections_are_separated(tmp_path):
    out = "| scenario | IAE |\n|---|---|\n| paper | 12420 |\n" + json.dumps({"paper/baseline": {
        "settling_time_s": 228.5, "max_rms_pct": 0.0}})
    code = f"print({out!r})"
    job = R.Job("ctl", "Closed loop", ("python", "-c", code), None, R.render_controllers, keep_markdown=True)
    text, failed = R.generate((job,), quick=False, scratch=tmp_path, commit="abc1234")
    assert failed == 0
    assert "| paper | baseline | 228.5 | 0 |" in text
    assert text.rindex("| paper | 12420 |") > text.index("| paper | baseline |")  # after the JSON table
    assert "abc1234.\n\n### Closed loop\n\n`python -c" in text


def test_readme_stays_a_short_guide_that_points_at_the_results():
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) < 250
    assert "make test" in text and "make results" in text and "docs/results.md" in text
    for link in ("docs/results.md", "docs/architecture.md", "docs/tuning.md"):
        assert (ROOT / link).is_file(), link
