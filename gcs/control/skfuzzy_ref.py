"""The same rule bases built in scikit-fuzzy: the reference oracle.

Used by the tests (exactness of :mod:`gcs.control.fuzzy`) and by the
benchmark (scikit-fuzzy used the way its documentation shows: one
``ControlSystemSimulation.compute()`` per rover).
"""

from __future__ import annotations

import numpy as np

from .fuzzy import RuleBase


def build_control_system(rb: RuleBase):
    """A ``skfuzzy.control.ControlSystem`` equivalent to ``rb``."""
    import skfuzzy as fuzz
    from skfuzzy import control as ctrl

    universe = np.linspace(-1.0, 1.0, rb.universe_points)

    def terms(var, fv):
        peaks = np.linspace(-1.0, 1.0, len(var.terms))
        h = 2.0 / (len(var.terms) - 1)
        for label, p in zip(var.terms, peaks):
            a, c = max(-1.0, p - h), min(1.0, p + h)
            fv[label] = fuzz.trimf(universe, [a, p, c])

    ants = {}
    for v in rb.inputs:
        ants[v.name] = ctrl.Antecedent(universe, v.name)
        terms(v, ants[v.name])
    cons = {}
    for v in rb.outputs:
        cons[v.name] = ctrl.Consequent(universe, v.name, defuzzify_method="centroid")
        terms(v, cons[v.name])
    rules = []
    for ante_labels, cons_labels in rb.rule_labels():
        cond = None
        for v, lab in zip(rb.inputs, ante_labels):
            t = ants[v.name][lab]
            cond = t if cond is None else cond & t
        rules.append(ctrl.Rule(cond, tuple(cons[v.name][lab] for v, lab in zip(rb.outputs, cons_labels))))
    return ctrl.ControlSystem(rules)


def make_simulation(rb: RuleBase, cache: bool = False):
    from skfuzzy import control as ctrl

    return ctrl.ControlSystemSimulation(build_control_system(rb), cache=cache)


def evaluate_reference(rb: RuleBase, inputs: dict, sim=None) -> dict[str, np.ndarray]:
    """One ``compute()`` per point, as the scikit-fuzzy documentation does."""
    sim = sim or make_simulation(rb)
    n = len(next(iter(inputs.values())))
    out = {v.name: np.empty(n) for v in rb.outputs}
    for i in range(n):
        for name in rb.input_names:
            sim.input[name] = float(inputs[name][i])
        sim.compute()
        for v in rb.outputs:
            out[v.name][i] = sim.output[v.name]
    return out
