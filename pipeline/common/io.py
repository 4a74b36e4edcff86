"""Small, shared file helpers for stages: JSON with stable formatting, npz, stage timing."""

from __future__ import annotations

import json
import math
import os
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np


def _clean(obj: Any) -> Any:
    """JSON-safe: numpy scalars/arrays to Python, NaN/inf to None."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.floating, float)):
        f = float(obj)
        return f if math.isfinite(f) else None
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    return obj


def write_json(path: str | os.PathLike, data: Any) -> None:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(_clean(data), indent=2, sort_keys=True) + "\n")


def read_json(path: str | os.PathLike) -> Any:
    return json.loads(Path(path).read_text())


def save_npz(path: str | os.PathLike, **arrays: np.ndarray) -> None:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    np.savez(p, **arrays)


@contextmanager
def stage_timer(name: str):
    """Print the stage's wall time to stderr (the pipeline's per-stage timing)."""
    t0 = time.perf_counter()
    yield
    print(f"[{name}] wall time {time.perf_counter() - t0:.1f} s", file=sys.stderr)


def run_stage(main) -> None:
    """Run a stage's ``main()`` and exit: bad input (HexfdiError) ends with its clear message and
    exit code 1 instead of a traceback."""
    from pipeline.common.errors import HexfdiError

    try:
        code = main()
    except HexfdiError as exc:
        print(f"error: {exc}", file=sys.stderr)
        code = 1
    sys.exit(code or 0)
