"""The closed-loop study (stage ``recovery``): what a detected motor failure is worth when the
controller then reallocates around the motor and lands, as a function of who tells it and when.

The same faulty flights (same seeds, fault, onset) fly once per policy
(:mod:`pipeline.closedloop.policies`): ``none`` (nobody tells the controller), ``hexfdi`` (the
exported runtime in the loop), ``oracle_<d>`` (the right motor, d ms after the onset). Each flight's
outcome (:func:`pipeline.closedloop.outcomes.outcome`): crash or not, maximum tilt, altitude loss,
horizontal drift, touchdown speed, yaw rate, time to land. Healthy flights (a soak sample) fly with
the hexfdi policy in the loop: each reallocation there is a false one.

Params ``recovery`` (:data:`RECOVERY_KEYS`); scenarios (:mod:`pipeline.closedloop.scenarios`) name
an airframe, a mission (``hover`` or ``cruise`` at ``speed_ms``), the fault (``severity`` 0 = stop,
or ``partial`` [lo, hi] remaining thrust), and optionally ``gusts`` and ``payload_kg``. Units: s, ms
(delays), m, m/s, deg, rad/s.
"""
from __future__ import annotations

from typing import Any, Mapping

from pipeline.closedloop.checks import bounds, positive
from pipeline.closedloop.outcomes import Limits, outcome
from pipeline.closedloop.policies import policy_names, response_of
from pipeline.closedloop.scenarios import healthy_specs, scenario, scenario_specs
from pipeline.common.errors import ParamError
from pipeline.common.params import check_keys, require

RECOVERY_KEYS = ["seed", "full", "flights_per_scenario", "full_flights_per_scenario", "healthy_flights",
                 "full_healthy_flights", "healthy_flight_s", "onset_s", "post_fault_s", "descent_ms", "brake_ms2", "policies",
                 "limits", "batches", "scenarios"]
"""The keys of params ``recovery``."""


def run_study(recovery: Mapping[str, Any], simulate: Mapping[str, Any], airframes: Mapping[str, Any],
              soak: Mapping[str, Any], detector: str, parallel=None) -> dict:
    """Fly every scenario's faulty flights once per policy and the healthy flights with hexfdi in the
    loop. Returns {"rows": one outcome per (scenario, flight, policy), "healthy": one per healthy
    flight, "examples": {policy: FlightResult} of the first airframe's first complete stop, "policies",
    "no_detector": scenarios flown without hexfdi (the detector's motor count differs),
    "detector_motors"}. Deterministic by ``recovery.seed``."""
    from hexfdi_runtime import Detector
    from pipeline.closedloop.response import ClosedLoop, FlightResponse
    from pipeline.sim.config import sim_config_from_params
    from pipeline.sim.simulator import simulate_responses

    r = check_keys(dict(recovery), RECOVERY_KEYS, "recovery")
    seed = int(require(r, "seed", "recovery"))
    full = require(r, "full", "recovery")
    if not isinstance(full, bool):
        raise ParamError("recovery.full", f"must be true or false, got {full!r}")
    per = int(require(r, "full_flights_per_scenario" if full else "flights_per_scenario", "recovery"))
    n_healthy = int(require(r, "full_healthy_flights" if full else "healthy_flights", "recovery"))
    if per < 1 or n_healthy < 0:
        raise ParamError("recovery.flights_per_scenario", "flights per scenario must be >= 1, healthy flights >= 0")
    policies = policy_names(require(r, "policies", "recovery"), full)
    limits = Limits.from_params(require(r, "limits", "recovery"))
    closed = ClosedLoop(positive(require(r, "descent_ms", "recovery"), "recovery.descent_ms"),
                        positive(require(r, "brake_ms2", "recovery"), "recovery.brake_ms2"), detector)
    batches = int(require(r, "batches", "recovery"))
    scenarios = require(r, "scenarios", "recovery")
    if not isinstance(scenarios, Mapping) or not scenarios:
        raise ParamError("recovery.scenarios", "must be a mapping {name: {airframe, mission, ...}} with one or more")
    scs = [scenario(name, spec, simulate, r) for name, spec in scenarios.items()]   # every one checked first
    det_motors = Detector.load(detector, streaming=False).n_motors if "hexfdi" in policies else None

    # flights of one airframe fly together (each flight its scenario's tracks), the policies as copies
    groups: dict = {}
    for number, sc in enumerate(scs):
        af, cfg, specs = scenario_specs(sc, airframes, seed, number, per)
        g = groups.setdefault(af.name, {"af": af, "cfg": cfg, "items": []})
        pols = [p for p in policies if p != "hexfdi" or det_motors == af.n_motors]
        g["items"] += [(sc.name, s, cfg, p) for s in specs for p in pols]
    healthy_af = None
    if n_healthy and "hexfdi" in policies:
        fs = bounds(require(r, "healthy_flight_s", "recovery"), "recovery.healthy_flight_s", 1.0)
        healthy_af, hcfg, hspecs = healthy_specs(simulate, soak, airframes, seed + 1, fs, n_healthy)
        g = groups.setdefault(healthy_af.name, {"af": healthy_af, "cfg": hcfg, "items": []})
        g["items"] += [("healthy", s, hcfg, "hexfdi") for s in hspecs]
    rows, healthy, examples = [], [], {}
    for name, g in groups.items():
        items = g["items"]
        res = simulate_responses([it[1] for it in items], [response_of(it[3]) for it in items], g["af"], g["cfg"],
                                 closed, parallel=parallel, batches=batches, track_cfgs=[it[2] for it in items])
        for (sc_name, s, _, pol), fr in zip(items, res):
            o = outcome(fr, limits)
            o.update(scenario=sc_name, policy=pol, airframe=name)
            (healthy if sc_name == "healthy" else rows).append(o)
        drawn = next((it[1].flight_id for it in items if it[0] != "healthy" and it[1].severity == 0), None)
        if not examples and drawn is not None:      # the first airframe's first complete stop, every policy
            examples = {it[3]: fr for it, fr in zip(items, res) if it[1].flight_id == drawn and it[0] != "healthy"}
    return {"rows": rows, "healthy": healthy, "examples": examples, "policies": policies,
            "no_detector": sorted({sc.name for sc in scs if "hexfdi" in policies and
                                   not any(o["scenario"] == sc.name and o["policy"] == "hexfdi" for o in rows)}),
            "detector_motors": det_motors, "full": full, "seed": seed}
