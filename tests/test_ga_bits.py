"""The GA's batch is bit for bit main's (issue 15, session 8: the batch's per-step cost was cut).

Recorded from main at b2374fb (before the speed work) on the shipped training set
(gcs.tuning.sets.training_cases(1): start approach, motion frame and spare-speed rejoin as shipped):
J of 12 seeded gain sets in one batch, and a short GA (6 generations x 6, seed 1). Every value is
compared exactly (float.hex): a speed change to the controllers, the harness or the criteria that
moves one bit of one trajectory moves these."""

from __future__ import annotations

import numpy as np
import pytest

from gcs.control.formation import FuzzyFormationController
from gcs.lab.fitness import batch_objective, bounds_arrays
from gcs.tuning.ga import tune
from gcs.tuning.sets import training_cases

#: batch_objective of default_rng(7).uniform(lo, hi, (12, 10)) on training_cases(1), criterion itae.
RECORDED_J12 = (
    "0x1.795aa4d829cc8p+13", "0x1.162a152c2ee39p+13", "0x1.217508e9980e9p+13", "0x1.53334ddb5ba5fp+13",
    "0x1.41916db2e168bp+13", "0x1.59e79269277f3p+13", "0x1.364e6b02bec2fp+13", "0x1.278484dd6816fp+13",
    "0x1.0c237457e30f7p+13", "0x1.b4624f74e3d54p+12", "0x1.4e8d1dc61fdffp+13", "0x1.855e921fb6f08p+13",
)
#: tune(training_cases(1), 6 generations, population 6, itae, seed 1): best genes, best J, history.
RECORDED_SHORT_GA = (
    ("0x1.420c49ba5e354p-2", "0x1.b48c4a998a46cp-1", "0x1.ac39d11bdefbdp-6", "0x1.1889d59058c97p-6",
     "0x1.5803f5e88d29dp-5", "0x1.5a75f4db00cf1p-5", "0x1.07e76c8b43958p+2", "0x1.818d2ce5f63dfp-1",
     "0x1.2ef1bf906edbcp-3", "0x1.8bac7613d0f60p-5"),
    "0x1.ea1a33b0a578fp+12",
    ("0x1.2cf59eeed3983p+13", "0x1.0a7e52bc5f497p+13", "0x1.0a7e52bc5f497p+13", "0x1.f801393b395f8p+12",
     "0x1.f7f65d5382ffcp+12", "0x1.ea75f8bb16404p+12", "0x1.ea1a33b0a578fp+12"),
)


def _hex(values):
    return tuple(float(v).hex() for v in values)


@pytest.fixture(scope="module")
def setup():
    cases = training_cases(1)
    return cases, FuzzyFormationController(cases.cases[0].scenario.formation(), surface=True)


def _solutions():
    lo, hi = bounds_arrays()
    return np.random.default_rng(7).uniform(lo, hi, (12, 10))


def test_batch_J_is_bit_for_bit_the_recorded_one(setup):
    cases, template = setup
    sol = _solutions()
    assert _hex(batch_objective(cases, sol, "itae", controller=template)) == RECORDED_J12
    # the comparison can fail: one ulp on one gene of one solution moves its J
    sol[3, 0] = np.nextafter(sol[3, 0], np.inf)
    moved = _hex(batch_objective(cases, sol, "itae", controller=template))
    assert moved[3] != RECORDED_J12[3] and moved[:3] == RECORDED_J12[:3]


def test_short_ga_is_bit_for_bit_the_recorded_one(setup):
    cases, template = setup
    r = tune(cases, 6, 6, "itae", 1, controller=template)
    assert (_hex(r.best_gains.as_vector()), float(r.best_J).hex(), _hex(r.history_J)) == RECORDED_SHORT_GA
