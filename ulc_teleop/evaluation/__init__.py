"""Tracking-accuracy evaluation of whole-body controllers (the ULC paper's table).

``metrics`` defines the errors (E_v, E_w, E_h, E_y, E_p, E_r, E_a, fall rate,
time-to-fall), ``harness`` runs parallel simulated G1s through the scenarios
(whole, edge, loaded, mutation) and the reachable-range sweep, ``report``
writes the Markdown table and the PNG plot.  The command line is
``ulc-teleop eval``.
"""

from ulc_teleop.evaluation.harness import PROFILES, SCENARIOS, Profile, Scenario, evaluate, reachable_range
from ulc_teleop.evaluation.metrics import METRICS, TrackingAccumulator, step_errors

__all__ = ["PROFILES", "SCENARIOS", "Profile", "Scenario", "evaluate", "reachable_range", "METRICS",
           "TrackingAccumulator", "step_errors"]
