"""The closed-loop study (stage ``recovery``): what a detected motor failure is worth when the
controller then reallocates around the motor and lands, as a function of who tells it and when.

The same faulty flights (same seeds, fault, onset) fly once per policy
(:mod:`pipeline.closedloop.response`): ``none`` (nobody tells the controller), ``hexfdi`` (the exported
runtime in the loop), ``oracle_<d>`` (the right motor, d ms after the onset). Each flight's
outcome (:func:`outcome`): crash or not, maximum tilt, altitude loss, horizontal drift,
touchdown speed, yaw rate, time to land. Healthy flights (a soak sample) fly with the hexfdi policy
in the loop: each reallocation there is a false one.

Params ``recovery`` (:data:`RECOVERY_KEYS`); scenarios name an airframe, a mission (``hover`` or
``cruise`` at ``speed_ms``), the fault (``severity`` 0 = stop, or ``partial`` [lo, hi] remaining
thrust), and optionally ``gusts`` and ``payload_kg``. Units: s, ms (delays), m, m/s, deg, rad/s.
"""

from __future__ import annotations

import copy
import math
from collections import Counter
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from pipeline.closedloop.metrics import headline_numbers
from pipeline.common.errors import ParamError
from pipeline.common.params import check_keys, require

RECOVERY_KEYS = ["seed", "full", "flights_per_scenario", "full_flights_per_scenario", "healthy_flights",
                 "full_healthy_flights", "healthy_flight_s", "onset_s", "post_fault_s", "descent_ms", "brake_ms2", "policies",
                 "limits", "batches", "scenarios"]
"""The keys of params ``recovery``."""
LIMIT_KEYS = ["touchdown_ms", "tilt_deg", "box_m"]
POLICY_KEYS = ["none", "hexfdi", "oracle_delays_ms", "full_oracle_delays_ms"]
SCENARIO_KEYS = {"airframe", "mission", "speed_ms", "severity", "partial", "gusts", "payload_kg", "onset_s"}
GUSTS = {"gust_probability": 1.0, "gust_max_ms": 8.0, "turbulence_std_ms": 1.0}
"""The wind of a ``gusts: true`` scenario: a (1 - cos) gust in every flight, up to 8 m/s, stronger turbulence."""


@dataclass(frozen=True)
class Limits:
    """What counts as a crash: a ground impact faster than ``touchdown_ms`` (m/s, down), a tilt beyond
    ``tilt_deg`` (deg), or leaving the box: more than ``box_m`` (m) horizontally from the position
    setpoints' path (the mission's, or the landing's once told: :func:`path_distance_m`), or that
    much above the altitude setpoint."""

    touchdown_ms: float
    tilt_deg: float
    box_m: float

    @classmethod
    def from_params(cls, p: Mapping[str, Any]) -> "Limits":
        p = check_keys(dict(p or {}), LIMIT_KEYS, "recovery.limits")
        vals = {k: _positive(require(p, k, "recovery.limits"), f"recovery.limits.{k}") for k in LIMIT_KEYS}
        return cls(**vals)


def _positive(v: Any, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not (v > 0 and math.isfinite(v)):
        raise ParamError(where, f"must be a number > 0, got {v!r}")
    return float(v)


def _range(v: Any, where: str, lo: float = 0.0, hi: float = math.inf) -> list[float]:
    if not (isinstance(v, (list, tuple)) and len(v) == 2 and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                                  for x in v) and lo <= v[0] <= v[1] <= hi):
        raise ParamError(where, f"must be [low, high] with {lo:g} <= low <= high <= {hi:g}, got {v!r}")
    return [float(v[0]), float(v[1])]


def policy_names(policies: Mapping[str, Any], full: bool = False) -> list[str]:
    """The policies of params ``recovery.policies`` in report order: none, hexfdi, oracle_<d> (d ms),
    the delays of ``full_oracle_delays_ms`` for the full study (``full``; ``oracle_delays_ms`` when
    it is not given)."""
    p = check_keys(dict(policies or {}), POLICY_KEYS, "recovery.policies")
    names = []
    for k in ("none", "hexfdi"):
        v = require(p, k, "recovery.policies")
        if not isinstance(v, bool):
            raise ParamError(f"recovery.policies.{k}", f"must be true or false, got {v!r}")
        if v:
            names.append(k)
    key = "full_oracle_delays_ms" if full and "full_oracle_delays_ms" in p else "oracle_delays_ms"
    delays = require(p, key, "recovery.policies") or []
    if not isinstance(delays, (list, tuple)) or not all(isinstance(d, (int, float)) and not isinstance(d, bool)
                                                         and d >= 0 for d in delays):
        raise ParamError(f"recovery.policies.{key}", f"must be a list of delays >= 0 (ms), got {delays!r}")
    names += [oracle_name(d) for d in sorted(set(float(d) for d in delays))]
    if not names:
        raise ParamError("recovery.policies", "no policy is on")
    return names


def oracle_name(delay_ms: float) -> str:
    return f"oracle_{delay_ms:g}"


def response_of(name: str):
    """The :class:`pipeline.closedloop.response.FlightResponse` of a policy name."""
    from pipeline.closedloop.response import FlightResponse

    if name.startswith("oracle_"):
        return FlightResponse("oracle", delay_s=float(name[len("oracle_"):]) / 1000.0)
    return FlightResponse(name)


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
        v = _positive(require(spec, "speed_ms", where), f"{where}.speed_ms")
        m["weights"] = {"survey": 1.0}
        m["survey_speed_ms"] = [v, v]
        m["survey_line_m"] = [max(150.0, 12.0 * v), max(150.0, 12.0 * v)]
    else:
        raise ParamError(f"{where}.mission", f"must be hover or cruise, got {mission!r}")
    m["onset_s"] = _range(spec.get("onset_s", require(recovery, "onset_s", "recovery")), f"{where}.onset_s")
    m["post_fault_s"] = _positive(require(recovery, "post_fault_s", "recovery"), "recovery.post_fault_s")
    m["log_start_fraction"] = 0.0                # the detector on the vehicle streams from arming
    m["healthy_extra_s"] = 0.0
    if "payload_kg" in spec:
        m["payload_kg"] = _range(spec["payload_kg"], f"{where}.payload_kg")
    sim["mission"] = m
    if spec.get("gusts", False):
        sim["wind"] = {**dict(sim.get("wind") or {}), **GUSTS}
    severity = None
    if "severity" in spec and "partial" in spec:
        raise ParamError(where, "give severity (a number) or partial ([low, high]), not both")
    if "severity" in spec:
        severity = float(_range([spec["severity"], spec["severity"]], f"{where}.severity", 0.0, 1.0)[0])
    elif "partial" in spec:
        sim["faults"] = {**dict(sim.get("faults") or {}), "stop_fraction": 0.0,
                         "partial_severity": _range(spec["partial"], f"{where}.partial", 0.0, 1.0)}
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


# --------------------------------------------------------------------------- outcomes


def tilt_rad(euler_rad: np.ndarray) -> np.ndarray:
    """The angle between body z and the vertical (rad) from [roll, pitch, yaw] rows (T, 3)."""
    return np.arccos(np.clip(np.cos(euler_rad[:, 0]) * np.cos(euler_rad[:, 1]), -1.0, 1.0))


def path_distance_m(pos_m: np.ndarray, sp_m: np.ndarray, landing: np.ndarray) -> np.ndarray:
    """(T,) each sample's horizontal distance (m) from the path of the position setpoints of its
    phase: the nearest of the mission's setpoints (every sample before ``landing``, (T,) bool) or of
    the landing's (the samples from it on). A box around the mission, not around its moving
    setpoint: a vehicle on the survey line behind a setpoint that runs ahead of what it can fly
    (a slow vehicle at its tilt limit) is on the mission, one that leaves the line sideways is not.
    The setpoints are the 50 Hz log's (0.24 m apart at 12 m/s), the distance to the nearest one is
    within half that of the distance to the line through them. NaN positions give NaN."""
    from scipy.spatial import cKDTree

    pos_m, sp_m = np.asarray(pos_m, float), np.asarray(sp_m, float)
    out = np.full(len(pos_m), np.nan)
    landing = np.asarray(landing, bool)
    for phase in (~landing, landing):
        pts = sp_m[phase, :2]
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        q = phase & np.all(np.isfinite(pos_m[:, :2]), axis=1)
        if len(pts) and q.any():
            out[q] = cKDTree(pts).query(pos_m[q, :2])[0]
    return out


def outcome(r, limits: Limits) -> dict:
    """One flight's outcome from its :class:`pipeline.sim.simulator.FlightResult` (with ``response``).

    After the onset (the whole flight for a healthy one): ``max_tilt_deg``; ``onset_tilt_deg`` the
    tilt at the onset (a vehicle at its tilt limit has the least margin); ``tilt_limit_ms`` when
    the tilt first passed ``limits.tilt_deg``, ms after the onset (NaN: never); ``alt_loss_m`` the most the
    vehicle fell below its altitude setpoint (the mission's, or the landing's descent once told);
    ``drift_m`` the largest horizontal distance from its position setpoint; ``yaw_rate_rad_s`` the
    largest logged |yaw rate|; ``touchdown_ms`` the vertical speed at ground contact (NaN: still
    flying at the end); ``time_to_land_s`` from the onset to a touchdown that is not a crash (NaN:
    none). ``crash``: an impact faster than the limit, a tilt beyond it, leaving the box, or a state
    that overflowed (a tumbling vehicle); ``crash_reason`` the first of those that applies."""
    s, resp = r.spec, r.response or {}
    t = r.t_s
    after = t >= (s.onset_s - 1e-9 if s.fault_motor else -np.inf)
    if not after.any():
        after = np.ones(len(t), bool)
    pos, sp = r.pos_m[after], r.pos_sp_m[after]
    finite = bool(np.all(np.isfinite(pos)) and np.all(np.isfinite(r.euler_rad)))
    tilts = np.degrees(tilt_rad(r.euler_rad[after]))
    tilt = float(np.nanmax(tilts))
    over = np.flatnonzero(tilts > limits.tilt_deg)
    alt_loss = float(max(np.nanmax(pos[:, 2] - sp[:, 2]), 0.0))
    above = float(max(np.nanmax(sp[:, 2] - pos[:, 2]), 0.0))
    told_s = float(resp.get("told_s", np.inf)) if int(resp.get("told_motor", 0)) else np.inf
    drift = float(np.nanmax(path_distance_m(r.pos_m, r.pos_sp_m, t >= told_s)[after]))
    yaw_rate = float(np.nanmax(np.abs(r.rates_rad_s[after, 2].astype(np.float64))))
    impact = r.end_reason == "impact"
    vz = float(resp.get("impact_vz_ms", np.nan)) if impact else float("nan")
    reasons = []
    if not finite:
        reasons.append("diverged")
    if impact and not vz <= limits.touchdown_ms:
        reasons.append("impact")
    if tilt > limits.tilt_deg:
        reasons.append("tilt")
    if drift > limits.box_m or above > limits.box_m:
        reasons.append("box")
    crash = bool(reasons)
    told_motor = int(resp.get("told_motor", 0))
    return {
        "flight_id": s.flight_id, "fault_motor": int(s.fault_motor), "severity": float(s.severity),
        "onset_s": float(s.onset_s), "crash": crash, "crash_reason": reasons[0] if reasons else "",
        "max_tilt_deg": tilt, "onset_tilt_deg": float(tilts[0]) if len(tilts) else float("nan"),
        "tilt_limit_ms": 1000.0 * float(t[after][over[0]] - s.onset_s) if len(over) and s.fault_motor else float("nan"),
        "alt_loss_m": alt_loss, "drift_m": drift, "yaw_rate_rad_s": yaw_rate,
        "touchdown_ms": vz, "time_to_land_s": float(r.end_s - s.onset_s) if impact and not crash else float("nan"),
        "told_motor": told_motor,
        "told_delay_ms": 1000.0 * (told_s - s.onset_s) if told_motor and s.fault_motor else float("nan"),
        "told_s": told_s if told_motor else float("nan"),
        "right_motor": bool(told_motor and told_motor == s.fault_motor),
        "payload_kg": float(s.payload_kg), "duration_s": float(t[-1] - t[0]) if len(t) else 0.0,
    }


def survival_table(rows: Sequence[dict], policies: Sequence[str]) -> dict:
    """Per scenario and policy: flights, survival rate, and the medians of the outcomes; rows carry
    ``scenario`` and ``policy``. Also ``all_<airframe>`` pools per airframe and fault kind."""
    out: dict = {}
    groups: dict = {}
    for r in rows:
        groups.setdefault((r["scenario"], r["policy"]), []).append(r)
        groups.setdefault((f"all_{r['airframe']}_{'stop' if r['severity'] == 0 else 'partial'}", r["policy"]), []).append(r)
    for (sc, pol), rs in sorted(groups.items(), key=lambda kv: (kv[0][0], policies.index(kv[0][1]))):
        out.setdefault(sc, {})[pol] = summary(rs)
    return out


def summary(rs: Sequence[dict]) -> dict:
    """Flights, survivals, survival rate and the outcome medians (NaN-free) of some flights' rows."""
    med = lambda k: _nanmedian([r[k] for r in rs])
    told = [r for r in rs if r["told_motor"]]
    return {"flights": len(rs), "survived": int(sum(not r["crash"] for r in rs)),
            "survival": float(np.mean([not r["crash"] for r in rs])) if rs else None,
            "max_tilt_deg_median": med("max_tilt_deg"), "alt_loss_m_median": med("alt_loss_m"),
            "alt_loss_m_max": _nanmax([r["alt_loss_m"] for r in rs]),
            "drift_m_median": med("drift_m"), "yaw_rate_rad_s_median": med("yaw_rate_rad_s"),
            "touchdown_ms_median": med("touchdown_ms"), "time_to_land_s_median": med("time_to_land_s"),
            "told": len(told), "wrong_motor": int(sum(not r["right_motor"] for r in told)),
            "told_delay_ms_median": _nanmedian([r["told_delay_ms"] for r in told if r["right_motor"]]),
            "crash_reasons": {k: int(sum(r["crash_reason"] == k for r in rs))
                              for k in ("impact", "tilt", "box", "diverged") if any(r["crash_reason"] == k for r in rs)}}


def _nanmedian(v) -> float | None:
    a = np.asarray([x for x in v if x is not None and np.isfinite(x)], float)
    return float(np.median(a)) if len(a) else None


def _nanmax(v) -> float | None:
    a = np.asarray([x for x in v if x is not None and np.isfinite(x)], float)
    return float(np.max(a)) if len(a) else None


def hexfdi_costs(rows: Sequence[dict]) -> list[dict]:
    """The flights that crashed with ``hexfdi`` but not with ``oracle_0``, and why: ``wrong_motor``
    (the alarm named another motor), ``no_alarm`` (never told), else ``delay`` (told the right motor
    ``told_delay_ms`` after the onset; ``oracle_at_delay`` whether the oracle at the nearest larger
    delay of the study survived)."""
    by = {(r["scenario"], r["flight_id"], r["policy"]): r for r in rows}
    oracles = sorted({float(p[len("oracle_"):]) for (_, _, p) in by if p.startswith("oracle_")})
    out = []
    for (sc, fid, pol), r in sorted(by.items()):
        if pol != "hexfdi" or not r["crash"]:
            continue
        o0 = by.get((sc, fid, oracle_name(0.0)))
        if o0 is None or o0["crash"]:
            continue
        why = "no_alarm" if not r["told_motor"] else "wrong_motor" if not r["right_motor"] else "delay"
        item = {"scenario": sc, "flight_id": fid, "fault_motor": r["fault_motor"], "told_motor": r["told_motor"],
                "told_delay_ms": r["told_delay_ms"], "why": why, "crash_reason": r["crash_reason"],
                "onset_tilt_deg": r.get("onset_tilt_deg"), "tilt_limit_ms": r.get("tilt_limit_ms")}
        if why == "delay":       # the oracles at the study's delays just below and above hexfdi's
            below = [d for d in oracles if d <= r["told_delay_ms"] + 1e-6][-1:]
            above = [d for d in oracles if d > r["told_delay_ms"] + 1e-6][:1]
            item["oracles_around"] = [{"delay_ms": d, "survived": not by[(sc, fid, oracle_name(d))]["crash"]}
                                      for d in below + above if (sc, fid, oracle_name(d)) in by]
        out.append(item)
    return out


# --------------------------------------------------------------------------- the report


def _pct(x) -> str:
    return "-" if x is None else f"{100 * x:.0f} %"


def _num(x, fmt: str = ".1f") -> str:
    return "-" if x is None or (isinstance(x, float) and not np.isfinite(x)) else format(x, fmt)


def report_md(report: Mapping[str, Any], figure: str = "recovery.png", flights_figure: str = "recovery_flights.png") -> str:
    """reports/recovery.md from the report dict (:func:`pipeline.stages.recovery` writes both)."""
    pols = report["policies"]
    lines = ["# Closed loop: detection, reallocation, landing", "",
             f"Made by `{report['command']}` ({'full study' if report['full'] else 'default size'}; "
             f"{report['faulty_flights']} faulty flights per policy, {report['healthy']['flights']} healthy; "
             f"seed {report['seed']}; {report['seconds']:.0f} s). "
             + ("The full study: `python -m pipeline.stages.recovery --full` (writes reports/recovery_full.md) or "
                "`dvc exp run -S recovery.full=true`." if not report["full"] else ""), "",
             "Each faulty flight flies once per policy: the same vehicle, mission, fault and onset. A told controller "
             "drops the named motor from its allocation, brakes to a stop at "
             f"{report['brake_ms2']:g} m/s^2 and lands at {report['descent_ms']:g} m/s. Crash: touchdown faster than {report['limits']['touchdown_ms']:g} m/s, "
             f"tilt beyond {report['limits']['tilt_deg']:g} deg, or more than {report['limits']['box_m']:g} m from the "
             "position setpoint. [docs/recovery.md](../docs/recovery.md) has the method.", "",
             "## Survival rate per scenario and policy", "",
             "| scenario | flights | " + " | ".join(pols) + " |", "|---|---|" + "---|" * len(pols)]
    surv = report["survival"]
    for sc in sorted(surv, key=lambda s: (s.startswith("all_"), s)):
        row = surv[sc]
        n = next(iter(row.values()))["flights"]
        lines.append(f"| {sc} | {n} | " + " | ".join(_pct((row.get(p) or {}).get("survival")) for p in pols) + " |")
    lines += ["", "`all_<airframe>_<stop|partial>` pools the airframe's scenarios by fault kind. "
              + (f"hexfdi is not flown on {', '.join(report['no_detector'])}: the shipped detector is a "
                 f"{report['detector_motors']}-motor detector." if report.get("no_detector") else ""), "",
              "## Outcomes (medians over the flights; pooled per airframe and fault kind)", "",
              "| pool | policy | survival | max tilt deg | alt loss m (max) | drift m | yaw rate rad/s | touchdown m/s | "
              "time to land s | told (wrong) | delay ms | crashes by reason |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for sc in sorted(s for s in surv if s.startswith("all_")):
        for p in pols:
            x = surv[sc].get(p)
            if not x:
                continue
            lines.append(f"| {sc} | {p} | {_pct(x['survival'])} | {_num(x['max_tilt_deg_median'], '.0f')} | "
                         f"{_num(x['alt_loss_m_median'], '.2f')} ({_num(x['alt_loss_m_max'], '.1f')}) | "
                         f"{_num(x['drift_m_median'])} | {_num(x['yaw_rate_rad_s_median'])} | "
                         f"{_num(x['touchdown_ms_median'], '.2f')} | {_num(x['time_to_land_s_median'])} | "
                         f"{x['told']} ({x['wrong_motor']}) | {_num(x['told_delay_ms_median'], '.0f')} | "
                         f"{', '.join(f'{k} {v}' for k, v in x['crash_reasons'].items()) or '-'} |")
    g = report["goal"]
    h = report["healthy"]
    lines += ["", "## The goal", "",
              f"- hexa complete stops: survival with hexfdi {_pct(g['hexfdi'])}, oracle_0 {_pct(g['oracle_0'])}, none "
              f"{_pct(g['none'])}: the gap to oracle_0 is {_num(g['gap_pp'], '.1f')} percentage points "
              f"(goal <= {g['max_gap_pp']:g}): **{'met' if g['gap_met'] else 'missed'}**.",
              f"- healthy flights in the loop (a soak sample: {h['flights']} flights, {h['hours']:.2f} h): "
              f"{h['reallocated']} reallocated: **{'met' if h['reallocated'] == 0 else 'missed'}**."]
    costs = report["hexfdi_costs"]
    if costs:
        count = lambda key: ", ".join(f"{k} {v}" for k, v in sorted(Counter(c[key] for c in costs).items()))
        lines += ["", f"What costs it: {len(costs)} flights lost with hexfdi that oracle_0 saves, by cause ({count('why')}: "
                      f"delay = the right motor named, later than the oracle) and by scenario ({count('scenario')}):", "",
                  "| scenario | flight | failed motor | told motor | delay ms | why | crash | tilt at onset deg | "
                  f"past {report['limits']['tilt_deg']:g} deg at ms | the oracle at the delays around it |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for c in costs:
            around = ", ".join(f"oracle_{o['delay_ms']:g} {'survives' if o['survived'] else 'crashes'}"
                               for o in c.get("oracles_around", []))
            lines.append(f"| {c['scenario']} | {c['flight_id']} | {c['fault_motor']} | {c['told_motor'] or '-'} | "
                         f"{_num(c['told_delay_ms'], '.0f')} | {c['why']} | {c['crash_reason']} | "
                         f"{_num(c.get('onset_tilt_deg'), '.0f')} | {_num(c.get('tilt_limit_ms'), '.0f')} | {around or '-'} |")
    d = report.get("hexfdi_delay_ms") or {}
    if d.get("n"):
        lines += ["", f"hexfdi's delay (right motor, {d['n']} flights): median {d['median']:.0f} ms, "
                      f"p90 {d['p90']:.0f} ms, max {d['max']:.0f} ms."]
    lines += ["", f"![survival against delay]({figure})", "", f"![one flight per policy]({flights_figure})", ""]
    return "\n".join(lines)


# --------------------------------------------------------------------------- the study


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
    closed = ClosedLoop(_positive(require(r, "descent_ms", "recovery"), "recovery.descent_ms"),
                        _positive(require(r, "brake_ms2", "recovery"), "recovery.brake_ms2"), detector)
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
        fs = _range(require(r, "healthy_flight_s", "recovery"), "recovery.healthy_flight_s", 1.0)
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


def build_report(study: Mapping[str, Any], recovery: Mapping[str, Any], command: str, seconds: float,
                 max_gap_pp: float = 5.0) -> dict:
    """The JSON report of a :func:`run_study` result."""
    rows, healthy, pols = study["rows"], study["healthy"], study["policies"]
    surv = survival_table(rows, pols)
    pooled = surv.get("all_typhoon_h480_stop", {})
    get = lambda p: (pooled.get(p) or {}).get("survival")
    hx, o0 = get("hexfdi"), get(oracle_name(0.0))
    gap = None if hx is None or o0 is None else 100.0 * (o0 - hx)
    delays = np.asarray([o["told_delay_ms"] for o in rows if o["policy"] == "hexfdi" and o["right_motor"]], float)
    hours = sum(o.get("duration_s", 0.0) for o in healthy) / 3600.0
    report = {
        "command": command, "full": study["full"], "seed": study["seed"], "seconds": round(seconds, 1),
        "policies": pols, "descent_ms": float(recovery["descent_ms"]), "brake_ms2": float(recovery["brake_ms2"]),
        "limits": dict(recovery["limits"]),
        "faulty_flights": len({(o["scenario"], o["flight_id"]) for o in rows}),
        "faulty_flights_per_airframe": {a: len({(o["scenario"], o["flight_id"]) for o in rows if o["airframe"] == a})
                                        for a in sorted({o["airframe"] for o in rows})},
        "survival": surv,
        "goal": {"hexfdi": hx, "oracle_0": o0, "none": get("none"), "gap_pp": gap, "max_gap_pp": max_gap_pp,
                 "gap_met": gap is not None and gap <= max_gap_pp},
        "healthy": {"flights": len(healthy), "hours": hours, "reallocated": int(sum(bool(o["told_motor"]) for o in healthy)),
                    "reallocated_flights": [o["flight_id"] for o in healthy if o["told_motor"]]},
        "hexfdi_delay_ms": {"n": int(len(delays)), **({"median": float(np.median(delays)), "p90": float(np.percentile(delays, 90)),
                                                       "max": float(delays.max()), "values": delays.tolist()} if len(delays) else {})},
        "hexfdi_costs": hexfdi_costs(rows),
        "no_detector": study["no_detector"], "detector_motors": study["detector_motors"],
        "flights": rows,
    }
    report["headline"] = headline_numbers(report)
    return report
