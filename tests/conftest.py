"""Shared fixtures: short, quiet simulator settings so the suite stays fast on 2 cores."""

from __future__ import annotations

import copy
import os

import pytest

os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")
os.environ.setdefault("DVC_NO_ANALYTICS", "1")

# Short flights: ~1.3 s climb to 2 m, 1 s settle, fault 1 s into the mission part.
QUICK_SIM = {
    "seed": 7,
    "airframe": "typhoon_h480",
    "flights_per_motor": 1,
    "healthy_flights": 1,
    "mission": {
        "altitude_m": [2.0, 2.0],
        "onset_s": [1.0, 1.0],
        "post_fault_s": 1.5,
        "payload_kg": [0.0, 0.0],
        "weights": {"hover": 1.0},
    },
}
CALM = {"wind": {"mean_max_ms": 0.0, "turbulence_std_ms": 0.0, "gust_probability": 0.0}}


def merged(*blocks: dict) -> dict:
    """Deep-merge parameter blocks (later wins)."""
    out: dict = {}
    for b in blocks:
        for k, v in b.items():
            if isinstance(v, dict) and isinstance(out.get(k), dict):
                out[k] = merged(out[k], v)
            else:
                out[k] = copy.deepcopy(v)
    return out


@pytest.fixture
def quick_sim() -> dict:
    return merged(QUICK_SIM)


@pytest.fixture
def calm_sim() -> dict:
    return merged(QUICK_SIM, CALM)
