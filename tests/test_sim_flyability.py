"""The flyability check of drawn vehicles (pipeline/sim/flyability.py): it rejects the draws whose
rate loop oscillates, keeps the nominal vehicle, redraws deterministically on each flight's own
domain stream, and the default-like healthy hovers it lets through are steady."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest
from conftest import CALM, QUICK_SIM, merged

from pipeline.common.errors import ParamError
from pipeline.common.params import block, load_params
from pipeline.sim.airframes import airframe_from_params
from pipeline.sim.config import MISSIONS, sim_config_from_params
from pipeline.sim.dataset import simulate_dataset, write_dataset
from pipeline.sim.flyability import flyable_specs, redraw_summary, ring_decay_per_s
from pipeline.sim.flyability_study import steady_rate_rms
from pipeline.sim.scenario import DomainDraw, domain_draws, draw_domain, draw_spec, mixed_specs
from pipeline.sim.simulator import simulate_flights

HEXA = airframe_from_params("typhoon_h480")
# The steady-hover rate RMS no healthy default-like flight may exceed (rad/s, 3-axis norm of the logged
# rates from the mission start to the would-be onset). `python -m pipeline.sim.flyability_study`: the
# draws that pass the check hover at <= 0.19 rad/s over 15 s; the oscillating ones at 1-3.5 rad/s.
STEADY_HOVER_MAX_RAD_S = 0.3


def _default_sim(**over) -> dict:
    """params.yaml's simulate block (the default domain and check) with some keys merged over it."""
    return merged(block(load_params(), "simulate"), over)


def test_check_rejects_8_ms_latency_with_high_gains_and_keeps_the_nominal_vehicle():
    """Two steps (8 ms) of command latency with the rate gains 1.2x is the default domain's worst
    corner: in a hover it grows into a roll limit cycle. The check fails it, and passes the nominal
    vehicle and the same latency with the gains 0.8x, which hover steadily."""
    cfg = sim_config_from_params(merged(QUICK_SIM, CALM, {"mission": {"onset_s": [4.0, 4.0]}}))
    base = draw_spec(3, 0, 0, HEXA.n_motors, cfg, mission="hover")
    draws = {"nominal": DomainDraw(), "late_high_gain": DomainDraw(control_latency_steps=2, rate_gain_scale=1.2),
             "late_low_gain": DomainDraw(control_latency_steps=2, rate_gain_scale=0.8)}
    specs = [dataclasses.replace(base, flight_id=k, domain=d) for k, d in draws.items()]
    decay = dict(zip(draws, ring_decay_per_s(specs, HEXA, cfg)))
    assert decay["nominal"] > 6.0 and decay["late_low_gain"] > 2.0 > decay["late_high_gain"]
    assert decay["late_high_gain"] < 0.0                                    # it grows: unstable
    rms = {r.spec.flight_id: steady_rate_rms(r) for r in simulate_flights(specs, HEXA, cfg, progress=False)}
    assert rms["late_high_gain"] > 1.0                                      # the limit cycle, in flight
    assert rms["nominal"] < 0.05 and rms["late_low_gain"] < 0.05


def test_redraws_are_deterministic_from_each_flights_own_stream_and_spare_the_flights_that_pass():
    cfg = sim_config_from_params(_default_sim())
    specs = mixed_specs(5, HEXA.n_motors, cfg, 24)
    out = flyable_specs(specs, HEXA, cfg)
    assert out == flyable_specs(specs, HEXA, cfg)                           # same draws, same counts
    summary = redraw_summary(out)
    assert summary["redrawn_flights"] >= 2 and summary["min_decay_per_s"] >= cfg.flyability.min_decay_per_s
    for before, after in zip(specs, out):
        assert after.domain_ring_decay_per_s >= cfg.flyability.min_decay_per_s
        stream = list(itertools.islice(domain_draws(after.seed, after.index, HEXA.n_motors, cfg),
                                       after.domain_redraws + 1))
        assert stream[0] == before.domain == draw_domain(after.seed, after.index, HEXA.n_motors, cfg)
        assert after.domain == stream[-1]                                   # the stream's first passing draw
        earlier = [dataclasses.replace(after, domain=d) for d in stream[:-1]]
        if earlier:
            assert np.all(ring_decay_per_s(earlier, HEXA, cfg) < cfg.flyability.min_decay_per_s)
        # only the vehicle changes: the scenario is the flight's own
        assert dataclasses.replace(after, domain=before.domain, domain_redraws=0,
                                   domain_ring_decay_per_s=before.domain_ring_decay_per_s) == before
    # a flight's draw does not depend on the flights checked with it (the decay rate only to rounding)
    alone = flyable_specs(specs[7:9], HEXA, cfg)
    assert [(s.domain, s.domain_redraws) for s in alone] == [(s.domain, s.domain_redraws) for s in out[7:9]]
    np.testing.assert_allclose([s.domain_ring_decay_per_s for s in alone],
                               [s.domain_ring_decay_per_s for s in out[7:9]], rtol=1e-9)


def test_check_is_skipped_without_randomisation_or_when_off():
    nominal = sim_config_from_params(QUICK_SIM)
    specs = mixed_specs(5, HEXA.n_motors, nominal, 3)
    assert flyable_specs(specs, HEXA, nominal) == specs
    off = sim_config_from_params(_default_sim(flyability={"enabled": False}))
    specs = mixed_specs(5, HEXA.n_motors, off, 3)
    assert flyable_specs(specs, HEXA, off) == specs


def test_no_flyable_draw_is_an_error_naming_the_param():
    cfg = sim_config_from_params(_default_sim(domain={"control_latency_s": [0.008, 0.008],
                                                      "rate_gain_scale": [1.2, 1.2]},
                                              flyability={"max_draws": 3}))
    with pytest.raises(ParamError, match=r"simulate\.flyability\.max_draws.*no flyable vehicle in 3 draws"):
        flyable_specs(mixed_specs(5, HEXA.n_motors, cfg, 2), HEXA, cfg)


@pytest.mark.parametrize("key, value", [("kick_rad_s", [0.0, 0.0, 0.0]), ("kick_rad_s", [0.5, 0.5]),
                                        ("early_s", [0.5, 0.25]), ("late_s", [0.3, 1.0]), ("late_s", [0.75, 20.0]),
                                        ("max_draws", 0), ("max_draws", 2.5), ("enabled", "yes"),
                                        ("min_decay_per_s", "fast"), ("nonsense", 1)])
def test_bad_flyability_params_name_the_key(key, value):
    with pytest.raises(ParamError, match=r"simulate\.flyability"):
        sim_config_from_params({"flyability": {key: value}})


def test_no_healthy_default_like_hover_exceeds_the_steady_rate_rms(tmp_path):
    """Default params, 8 healthy hovers of 2 s after the climb: with the check every one hovers below
    STEADY_HOVER_MAX_RAD_S; without it the same flights hold one with a limit cycle (> 1 rad/s; seed
    2024, the default's, draws 8 ms latency with gains 1.03x for its flight 7).
    Logged-rate noise and topic hold are off: they are added to the log after the flight and would
    only measure themselves; so are payload events (a step, not a steady hover) and logs starting
    in flight. Battery sag and rotor wear stay as drawn."""
    sim = _default_sim(seed=2024, healthy_flights=8, flights_per_motor=0,
                       mission={"weights": {**{m: 0.0 for m in MISSIONS}, "hover": 1.0},
                                "onset_s": [2.0, 2.0], "post_fault_s": 0.1, "log_start_fraction": 0.0},
                       domain={"log_noise_rad_s": [0.0, 0.0], "topic_rate_hz": [0.0, 0.0]},
                       drift={"payload_event_probability": 0.0})
    results = simulate_dataset(sim, None, progress=False)
    rms = np.array([steady_rate_rms(r) for r in results])
    assert all(r.spec.fault_motor == 0 and r.spec.mission == "hover" for r in results)
    assert rms.max() < STEADY_HOVER_MAX_RAD_S, rms.round(3)
    manifest = write_dataset(results, tmp_path)
    assert manifest["domain_redraws"].sum() == redraw_summary([r.spec for r in results])["redraws"] > 0
    assert (manifest["domain_ring_decay_per_s"] >= 2.0).all()
    unchecked = simulate_dataset(merged(sim, {"flyability": {"enabled": False}}), None, progress=False)
    assert max(steady_rate_rms(r) for r in unchecked) > 1.0
