"""The closed loop's numbers beyond its report (reports/recovery.json, :mod:`pipeline.closedloop.report`):
the headline's three (:mod:`pipeline.reports.headline` reads them from the report's ``headline``) and what
MLflow logs as ``recovery.*`` (the track stage). Plain functions of the report dict, no imports."""

from __future__ import annotations

from typing import Any, Mapping


def headline_numbers(report: Mapping[str, Any]) -> dict:
    """Survival on the hexa's complete stops with hexfdi, none and oracle_0 (fractions), and the
    healthy flights reallocated (each one false)."""
    pooled = (report.get("survival") or {}).get("all_typhoon_h480_stop") or {}
    get = lambda p: (pooled.get(p) or {}).get("survival")
    return {"survival_hexfdi": get("hexfdi"), "survival_none": get("none"), "survival_oracle_0": get("oracle_0"),
            "healthy_reallocated": (report.get("healthy") or {}).get("reallocated")}


def recovery_metrics(report: Mapping[str, Any]) -> dict:
    """The numbers of reports/recovery.json that MLflow logs (``recovery.*``): survival rate per
    scenario (and pool) and policy, the goal's gap (percentage points), hexfdi's median delay (ms),
    the healthy flights reallocated and the faulty flights per airframe."""
    surv = {sc: {p: v["survival"] for p, v in row.items() if v.get("survival") is not None}
            for sc, row in (report.get("survival") or {}).items()}
    goal = report.get("goal") or {}
    return {"survival": surv, "gap_pp": goal.get("gap_pp"),
            "hexfdi_delay_ms_median": (report.get("hexfdi_delay_ms") or {}).get("median"),
            "healthy_reallocated": (report.get("healthy") or {}).get("reallocated"),
            "faulty_flights": report.get("faulty_flights_per_airframe") or {}}
