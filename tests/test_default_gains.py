"""`gcs simulate` and `gcs run` share one default gains file (gcs.data.DEFAULT_GAINS_NAME, issue 13 item 4).

Before, `gcs run` without ``[fleet] gains`` flew Table III (paper50) while `gcs simulate` used fleet.toml.
"""

import logging

from gcs.control.gains import DEFAULT_GAINS, load_gains
from gcs.data import DEFAULT_GAINS_NAME, gains_path, scenario_path


def _cfg(tmp_path, extra=""):
    from gcs.io.config import load_config
    from gcs.scenario import load_scenario

    names = load_scenario(scenario_path("paper")).names
    p = tmp_path / "fleet.toml"
    p.write_text(f'[fleet]\nname = "t"\nscenario = "{scenario_path("paper")}"\n{extra}'
                 + "".join(f'[[rovers]]\nrole = "{n}"\nurl = "udpin:127.0.0.1:{14550 + i}"\nsysid = {i + 1}\n'
                           for i, n in enumerate(names)))
    return load_config(p)


def test_gcs_run_without_gains_flies_the_simulate_default_and_says_so(tmp_path, caplog):
    from gcs.commands.simulate import DEFAULT_GAINS_NAME as SIM_DEFAULT
    from gcs.io.service import build_fleet

    assert SIM_DEFAULT == DEFAULT_GAINS_NAME == "fleet"
    with caplog.at_level(logging.INFO, logger="gcs.service"):
        fleet, _, _ = build_fleet(_cfg(tmp_path))
    want = load_gains(gains_path(DEFAULT_GAINS_NAME))
    assert fleet.mission.controller.gains == want and want != DEFAULT_GAINS  # not Table III any more
    assert f"gains: {gains_path(DEFAULT_GAINS_NAME)} (the default" in caplog.text


def test_table_iii_is_one_key_away(tmp_path):
    from gcs.io.service import build_fleet

    fleet, _, _ = build_fleet(_cfg(tmp_path, f'gains = "{gains_path("paper50")}"\n'))
    assert fleet.mission.controller.gains == DEFAULT_GAINS  # Table III, 50 generations
