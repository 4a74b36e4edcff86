"""Which flights the recovery study flies: its scenarios (params ``recovery.scenarios``), each an
airframe, a mission (``hover``, or ``cruise`` at ``speed_ms``), the fault (``severity`` 0 = stop, or
``partial`` [lo, hi] remaining thrust) and optionally ``gusts``, ``payload_kg`` and ``onset_s``; the
faulty flights of each and the healthy flights (a soak sample). Units: s, m, m/s."""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

from pipeline.closedloop.checks import bounds, positive
from pipeline.common.errors import ParamError
from pipeline.common.params import require

SCENARIO_KEYS = {"airframe", "mission", "speed_ms", "severity", "partial", "gusts", "payload_kg", "onset_s"}
GUSTS = {"gust_probability": 1.0, "gust_max_ms": 8.0, "turbulence_std_ms": 1.0}
"""The wind of a ``gusts: true`` scenario: a (1 - cos) gust in every flight, up to 8 m/s, stronger turbulence."""


@dataclass(frozen=True)
class Scenario:
    """One scenario: its simulate block and airframe name, its faults (``severity`` a number, or None
    with the simulate block's ``faults`` drawing partial losses)."""

    name: str
    airframe: str
    simulate: dict
    severity: float | None


def scenario(name: str, spec: Mapping[str, Any], simulate: Mapping[str, Any], recovery: Mapping[str, Any]) -> Scenario:
    """The simulate block of scenario ``name`` (params ``recovery.scenarios.<name>``): the training
    settings with its mission, speed, fault, wind and payload, and the recovery's onset and length."""
    where = f"recovery.scenarios.{name}"
    if not isinstance(spec, Mapping):
        raise ParamError(where, "must be a mapping")
    unknown = set(spec) - SCENARIO_KEYS
    if unknown:
        raise ParamError(where, f"unknown keys {sorted(unknown)} (known: {sorted(SCENARIO_KEYS)})")
    sim = copy.deepcopy(dict(simulate))
    m = dict(require(sim, "mission", "simulate"))
    mission = require(spec, "mission", where)
    if mission == "hover":
        m["weights"] = {"hover": 1.0}
        if "speed_ms" in spec:
            raise ParamError(f"{where}.speed_ms", "a hover has no speed")
    elif mission == "cruise":                   # a survey line at a constant speed (the fault in it)
        v = positive(require(spec, "speed_ms", where), f"{where}.speed_ms")
        m["weights"] = {"survey": 1.0}
        m["survey_speed_ms"] = [v, v]
        m["survey_line_m"] = [max(150.0, 12.0 * v), max(150.0, 12.0 * v)]
    else:
        raise ParamError(f"{where}.mission", f"must be hover or cruise, got {mission!r}")
    m["onset_s"] = bounds(spec.get("onset_s", require(recovery, "onset_s", "recovery")), f"{where}.onset_s")
    m["post_fault_s"] = positive(require(recovery, "post_fault_s", "recovery"), "recovery.post_fault_s")
    m["log_start_fraction"] = 0.0                # the detector on the vehicle streams from arming
    m["healthy_extra_s"] = 0.0
    if "payload_kg" in spec:
        m["payload_kg"] = bounds(spec["payload_kg"], f"{where}.payload_kg")
    sim["mission"] = m
    if spec.get("gusts", False):
        sim["wind"] = {**dict(sim.get("wind") or {}), **GUSTS}
    severity = None
    if "severity" in spec and "partial" in spec:
        raise ParamError(where, "give severity (a number) or partial ([low, high]), not both")
    if "severity" in spec:
        severity = float(bounds([spec["severity"], spec["severity"]], f"{where}.severity", 0.0, 1.0)[0])
    elif "partial" in spec:
        sim["faults"] = {**dict(sim.get("faults") or {}), "stop_fraction": 0.0,
                         "partial_severity": bounds(spec["partial"], f"{where}.partial", 0.0, 1.0)}
    else:
        raise ParamError(where, "needs severity (0: a complete stop) or partial ([low, high] remaining thrust)")
    return Scenario(name, str(require(spec, "airframe", where)), sim, severity)


def scenario_specs(sc: Scenario, airframes: Mapping[str, Any], seed: int, number: int, flights: int):
    """(airframe, SimConfig, specs): ``flights`` faulty flights of scenario ``sc``, the failed motor
    cycling 1..N; flight indices ``number * 100000 + n`` (scenario ``number`` in params order), each
    vehicle passing the flyability check."""
    from pipeline.sim.airframes import airframe_from_params
    from pipeline.sim.config import sim_config_from_params
    from pipeline.sim.flyability import flyable_specs
    from pipeline.sim.scenario import draw_spec

    af = airframe_from_params(sc.airframe, airframes)
    cfg = sim_config_from_params(sc.simulate, f"recovery.scenarios.{sc.name}")
    specs = [draw_spec(seed, number * 100000 + n, n % af.n_motors + 1, af.n_motors, cfg, sc.severity)
             for n in range(flights)]
    return af, cfg, flyable_specs(specs, af, cfg)


def healthy_specs(simulate: Mapping[str, Any], soak: Mapping[str, Any], airframes: Mapping[str, Any], seed: int,
                  flight_s: Sequence[float], flights: int):
    """(airframe, SimConfig, specs): ``flights`` healthy flights of the soak's settings (missions,
    landing at the end) with mission parts of ``flight_s`` (s), their logs from arming."""
    from pipeline.sim.airframes import airframe_from_params
    from pipeline.sim.config import sim_config_from_params
    from pipeline.sim.flyability import flyable_specs
    from pipeline.sim.scenario import mixed_specs
    from pipeline.soak.flights import soak_simulate_params

    sim, _ = soak_simulate_params(simulate, {"hours": 1.0, "flight_s": list(flight_s),
                                             "mission_weights": soak.get("mission_weights")})
    sim["mission"]["log_start_fraction"] = 0.0
    af = airframe_from_params(sim.get("airframe", "typhoon_h480"), airframes)
    cfg = sim_config_from_params(sim, "recovery (healthy flights)")
    return af, cfg, flyable_specs(mixed_specs(seed, af.n_motors, cfg, flights, fault_motor=0), af, cfg)
