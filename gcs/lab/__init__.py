"""The lab: harnesses that use the simulator (``sim``) as the plant.

In-process closed loop, exploration runs and cases, GA fitness, held-out
evaluation and their figures. This is the only part of ``gcs`` allowed to
import ``sim`` (tests/test_layers.py keeps it so): the ground station itself
(control, mapping, fleet, io, station) never sees the simulator.
"""
