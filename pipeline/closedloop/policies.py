"""The study's policies (params ``recovery.policies``): who tells the controller of a failed motor,
and when: ``none`` (nobody), ``hexfdi`` (the exported runtime in the loop), ``oracle_<d>`` (the right
motor, d ms after the onset); each name's :class:`pipeline.closedloop.response.FlightResponse`."""

from __future__ import annotations

from typing import Any, Mapping

from pipeline.common.errors import ParamError
from pipeline.common.params import check_keys, require

POLICY_KEYS = ["none", "hexfdi", "oracle_delays_ms", "full_oracle_delays_ms"]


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
    """The name of the oracle policy at ``delay_ms`` (ms): ``oracle_<d>``."""
    return f"oracle_{delay_ms:g}"


def response_of(name: str):
    """The :class:`pipeline.closedloop.response.FlightResponse` of a policy name."""
    from pipeline.closedloop.response import FlightResponse

    if name.startswith("oracle_"):
        return FlightResponse("oracle", delay_s=float(name[len("oracle_"):]) / 1000.0)
    return FlightResponse(name)
