"""Which healthy flights the soak flies (stage simulate_soak): the training settings with long
mission parts, params ``soak``. Kept apart from :mod:`pipeline.soak.scoring` (the scoring) so that the
simulated hours depend on the simulator and the params only."""

from __future__ import annotations

import math
from typing import Any, Mapping

from pipeline.common.errors import ParamError
from pipeline.common.params import require

SOAK_KEYS = ["seed", "hours", "flight_s", "mission_weights", "batches", "confidence", "ood_sets", "real_logs",
             "rule_variants"]
"""The keys of params ``soak`` (read by the simulate_soak and soak stages)."""


def soak_simulate_params(simulate: Mapping[str, Any], soak: Mapping[str, Any]) -> tuple[dict, int]:
    """The simulate block of the soak's flights and how many of them: the training settings with
    each mission part lasting ``soak.flight_s`` (s, drawn per flight; there is no fault, the
    flight ends there with a landing) and the missions of ``soak.mission_weights``; as many flights as give
    ``soak.hours`` at the mean length. The stage integrates them in ``soak.batches`` batches of
    flights of similar length (:func:`pipeline.sim.dataset.simulate_dataset`), two flights or more
    each: a flight integrated alone would differ in the last bits, so the split is a param, never
    the number of workers."""
    s = dict(soak)
    hours = float(s.get("hours", 0))
    if not hours > 0:
        raise ParamError("soak.hours", f"must be > 0, got {s.get('hours')}")
    fs = s.get("flight_s")
    if not (isinstance(fs, (list, tuple)) and len(fs) == 2 and 0 < float(fs[0]) <= float(fs[1])):
        raise ParamError("soak.flight_s", f"must be [min, max] seconds with 0 < min <= max, got {fs!r}")
    sim = {k: (dict(v) if isinstance(v, Mapping) else v) for k, v in simulate.items()}
    mission = dict(sim.get("mission") or {})
    post = float(require(mission, "post_fault_s", "simulate.mission"))
    mission["onset_s"] = [float(fs[0]) - post, float(fs[1]) - post] if float(fs[0]) > post else \
        [float(fs[0]), float(fs[1])]
    m = lambda key: require(mission, key, "simulate.mission")
    lead = float(m("arm_idle_s")) + float(m("hover_settle_s")) + \
        max(m("altitude_m") or [0.0]) / max(float(m("takeoff_speed_ms")), 1e-6)
    mission["max_duration_s"] = float(fs[1]) + post + lead + 1.0
    if s.get("mission_weights"):
        mission["weights"] = dict(s["mission_weights"])
    mission["land_at_end"] = True                 # every soak flight ends with a landing and touchdown
    mission["healthy_extra_s"] = 0.0              # its length is soak.flight_s
    sim["mission"] = mission
    n = max(1, math.ceil(hours * 3600.0 / (0.5 * (float(fs[0]) + float(fs[1])))))
    return sim, n
