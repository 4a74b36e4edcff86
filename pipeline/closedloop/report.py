"""The recovery study's report: per scenario and policy the survival and the outcomes' medians,
the flights hexfdi loses that the oracle saves, the JSON report (reports/recovery.json) and its
markdown tables (reports/recovery.md)."""

from __future__ import annotations

from collections import Counter
from typing import Any, Mapping, Sequence

import numpy as np

from pipeline.closedloop.metrics import headline_numbers
from pipeline.closedloop.policies import oracle_name


def build_report(study: Mapping[str, Any], recovery: Mapping[str, Any], command: str, seconds: float,
                 max_gap_pp: float = 5.0) -> dict:
    """The JSON report of a :func:`pipeline.closedloop.study.run_study` result."""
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
