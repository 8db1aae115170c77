"""The bring-up pacing knobs (gcs.fleet.pacing.PacingParams) as the ``[fleet.pacing]`` table of a
`gcs run` config: the values reach the fleet `gcs run` builds; unknown keys and bad values are
refused naming the file and the dotted key, and `gcs run` exits 2 with one line."""

from __future__ import annotations

import subprocess
import tomllib
from pathlib import Path

import pytest

from gcs.fleet.pacing import PacingParams
from gcs.io.config import ConfigError, config_from_dict, load_config
from tests.test_gcs_io import GCS, base_config

ROOT = Path(__file__).resolve().parents[1]


def test_the_pacing_table_reaches_the_fleet():
    from gcs.io.service import build_fleet

    assert config_from_dict(base_config(), Path("/x/fleet.toml")).pacing == PacingParams()  # the defaults
    path = ROOT / "deploy" / "fleet-sim.toml"
    data = tomllib.loads(path.read_text())
    data["fleet"]["pacing"] = {"frames_per_tick": 100, "max_frames_in_flight": 500, "jitter": 0.0,
                               "summary_interval_s": 2.5, "param_tries": 1}
    cfg = config_from_dict(data, path)
    want = PacingParams(frames_per_tick=100, max_frames_in_flight=500, jitter=0.0, summary_interval_s=2.5,
                        param_tries=1)
    assert cfg.pacing == want
    fleet = build_fleet(cfg)[0]
    assert fleet.params.pacing == want and fleet.pacing.p == want


@pytest.mark.parametrize("pacing, message", [
    ({"frames_per_tik": 10}, "unknown key 'fleet.pacing.frames_per_tik'"),
    ({"frames_per_tick": 0}, "key 'fleet.pacing.frames_per_tick' must be >= 1, got 0"),
    ({"jitter": 1.5}, "key 'fleet.pacing.jitter' must be in [0, 1], got 1.5"),
    ({"summary_interval_s": 0}, "key 'fleet.pacing.summary_interval_s' must be > 0"),
    ({"max_frames_in_flight": "many"}, "fleet.pacing.max_frames_in_flight"),
])
def test_bad_pacing_keys_are_refused_with_file_and_key(pacing, message):
    c = base_config()
    c["fleet"]["pacing"] = pacing
    with pytest.raises(ConfigError) as e:
        config_from_dict(c, Path("/x/fleet.toml"))
    assert message in str(e.value) and "/x/fleet.toml" in str(e.value)


def test_gcs_run_with_a_bad_pacing_value_exits_2_with_one_line(tmp_path):
    bad = tmp_path / "fleet.toml"
    bad.write_text('[fleet]\nname = "f"\nscenario = "s.toml"\n[fleet.pacing]\nframes_per_tick = -3\n')
    with pytest.raises(ConfigError):
        load_config(bad)
    r = subprocess.run([*GCS, "run", "--config", str(bad)], cwd=ROOT, capture_output=True, text=True, timeout=60)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert "'fleet.pacing.frames_per_tick' must be >= 1" in lines[0] and str(bad) in lines[0]
