"""The checks of params ``recovery``'s numbers, each naming the key it checks in its error."""

from __future__ import annotations

import math
from typing import Any

from pipeline.common.errors import ParamError


def positive(v: Any, where: str) -> float:
    """``v`` as a float: a finite number > 0 (not a bool), else a ParamError at ``where``."""
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not (v > 0 and math.isfinite(v)):
        raise ParamError(where, f"must be a number > 0, got {v!r}")
    return float(v)


def bounds(v: Any, where: str, lo: float = 0.0, hi: float = math.inf) -> list[float]:
    """``v`` as [low, high] floats with lo <= low <= high <= hi, else a ParamError at ``where``."""
    if not (isinstance(v, (list, tuple)) and len(v) == 2 and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                                  for x in v) and lo <= v[0] <= v[1] <= hi):
        raise ParamError(where, f"must be [low, high] with {lo:g} <= low <= high <= {hi:g}, got {v!r}")
    return [float(v[0]), float(v[1])]
