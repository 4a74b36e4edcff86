"""The alarm rule's params block, checked against the runtime's rule (``hexfdi_runtime.alarm``)."""

from __future__ import annotations

from typing import Any, Mapping

from hexfdi_runtime.alarm import DEFAULT_ALARM, check_alarm
from pipeline.common.errors import ParamError
from pipeline.common.params import block, check_keys, require_all


def alarm_block(params: Mapping[str, Any]) -> dict[str, Any]:
    """params.yaml's ``alarm`` block, every key of the runtime's rule (:data:`DEFAULT_ALARM`) set
    and none other: a missing or unknown key is a :class:`ParamError` naming ``alarm.<key>``."""
    a = check_keys(block(dict(params), "alarm"), list(DEFAULT_ALARM), "alarm")
    require_all(a, DEFAULT_ALARM, "alarm")
    try:
        return check_alarm(a)
    except ValueError as exc:
        raise ParamError("alarm", str(exc)) from exc
