"""Simulator physics and scenario tests (REFERENCE.md sections 2-4)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from conftest import CALM, QUICK_SIM, merged

from pipeline.common.errors import ParamError
from pipeline.sim.airframes import G, airframe_from_params, allocation_matrix
from pipeline.sim.config import sim_config_from_params
from pipeline.sim.dataset import simulate_dataset, write_dataset
from pipeline.sim.scenario import draw_spec
from pipeline.sim.simulator import simulate_flights

# REFERENCE.md Table 1.2: sign of (roll, pitch, yaw) rate change right after motor i stops.
TABLE_1_2 = {1: (+1, 0, +1), 2: (-1, 0, -1), 3: (-1, -1, +1), 4: (+1, +1, -1), 5: (+1, -1, -1), 6: (-1, +1, +1)}


def _stop_batch(airframe: str, severity: float = 0.0, extra: dict | None = None):
    params = merged(QUICK_SIM, CALM, extra or {})
    cfg = sim_config_from_params(params)
    af = airframe_from_params(airframe)
    specs = [draw_spec(11, i, i, af.n_motors, cfg, severity=severity, mission="hover") for i in range(af.n_motors + 1)]
    return af, simulate_flights(specs, af, cfg, progress=False)


@pytest.fixture(scope="module")
def hexa_stops():
    return _stop_batch("typhoon_h480")


@pytest.fixture(scope="module")
def quad_stops():
    return _stop_batch("quad_x")


def _onset_index(r) -> int:
    return int(np.searchsorted(r.t_s, r.spec.onset_s - 1e-9))


def _early_delta(r, steps: int = 2) -> np.ndarray:
    """Change of the body rates (rad/s) from the last sample before onset to `steps` samples after."""
    i = _onset_index(r)
    return r.rates_rad_s[i + steps].astype(float) - r.rates_rad_s[i - 1].astype(float)


def test_geometry_is_px4_hexa_x():
    af = airframe_from_params("typhoon_h480")
    unit = af.rotor_xy_m / 0.243
    np.testing.assert_allclose(unit, [[0, 1], [0, -1], [0.866, -0.5], [-0.866, 0.5], [0.866, 0.5], [-0.866, -0.5]])
    assert af.spin.tolist() == [1, -1, 1, -1, -1, 1]  # CW, CCW, CW, CCW, CCW, CW
    quad = airframe_from_params("quad_x")
    np.testing.assert_allclose(quad.rotor_xy_m / 0.255, [[0.707, 0.707], [-0.707, -0.707], [0.707, -0.707], [-0.707, 0.707]])
    assert quad.spin.tolist() == [-1, -1, 1, 1]
    mix = allocation_matrix(af)
    np.testing.assert_allclose(mix[:, 3], 1.0, atol=1e-9)  # collective 1 -> every motor 1


def test_hover_speed_from_airframe_numbers():
    af = airframe_from_params("typhoon_h480")
    # REFERENCE.md: hover at about 714 rad/s, u about 0.41, thrust/weight about 4.4
    assert af.hover_speed_rad_s() == pytest.approx(math.sqrt(2.665 * G / (6 * 8.54858e-6)))
    assert af.hover_speed_rad_s() == pytest.approx(714, abs=1)
    assert af.hover_command() == pytest.approx(0.41, abs=0.005)
    assert af.thrust_to_weight() == pytest.approx(4.4, abs=0.05)


def test_healthy_hover_holds_position(hexa_stops):
    af, res = hexa_stops
    r = res[0]
    assert r.spec.fault_motor == 0 and r.end_reason == "post_fault_elapsed"
    settled = r.t_s >= r.spec.mission_start_s
    err = np.linalg.norm(r.pos_m[settled] - np.array([0, 0, -2.0]), axis=1)
    assert err.max() < 0.15, f"hover drifted {err.max():.3f} m"
    assert np.abs(r.rates_rad_s[settled]).mean() < 0.02
    w = r.rotor_w_rad_s[settled]
    assert np.abs(w.mean(axis=0) / af.hover_speed_rad_s() - 1).max() < 0.03, w.mean(axis=0)


@pytest.mark.parametrize("motor", range(1, 7))
def test_hexa_motor_stop_signs_match_table_1_2(hexa_stops, motor):
    _, res = hexa_stops
    r = res[motor]
    assert r.spec.fault_motor == motor
    d = _early_delta(r)
    exp = TABLE_1_2[motor]
    for axis, name in enumerate(("roll", "pitch", "yaw")):
        if exp[axis] == 0:
            assert abs(d[axis]) < 0.15 * abs(d[0]), f"M{motor} {name} should stay ~0, got {d}"
        else:
            assert np.sign(d[axis]) == exp[axis], f"M{motor} {name}: delta {d}"
            assert abs(d[axis]) > 0.05


def test_quad_motor_stop_signs_match_geometry(quad_stops):
    af, res = quad_stops
    for motor in range(1, af.n_motors + 1):
        x, y = af.rotor_xy_m[motor - 1]
        # removing thrust T at (x, y): roll torque changes by +y T, pitch by -x T, yaw by +spin kM T
        exp = (np.sign(y), -np.sign(x), af.spin[motor - 1])
        d = _early_delta(res[motor])
        assert tuple(np.sign(d)) == tuple(exp), f"quad M{motor}: delta {d}, expected signs {exp}"


def test_hexa_stop_makes_yaw_diverge(hexa_stops):
    _, res = hexa_stops
    for r in res[1:]:
        i = _onset_index(r)
        half, one = r.rates_rad_s[i + 25, 2], r.rates_rad_s[min(i + 50, len(r.t_s) - 1), 2]
        assert abs(one) > 3.0, f"M{r.spec.fault_motor}: yaw rate 1 s after stop {one:.2f} rad/s"
        assert abs(one) > abs(half)
        assert np.sign(one) == TABLE_1_2[r.spec.fault_motor][2]


def test_healthy_waypoint_flight_tracks_setpoints():
    params = merged(QUICK_SIM, CALM, {"mission": {"weights": {"waypoints": 1.0}, "altitude_m": [3.0, 3.0],
                                                  "onset_s": [8.0, 8.0], "post_fault_s": 0.5,
                                                  "speed_ms": [2.0, 3.0]}})
    cfg = sim_config_from_params(params)
    af = airframe_from_params("typhoon_h480")
    spec = draw_spec(3, 0, 0, 6, cfg, mission="waypoints")
    (r,) = simulate_flights([spec], af, cfg, progress=False)
    flying = r.t_s >= spec.mission_start_s
    moved = np.linalg.norm(r.pos_sp_m[flying, :2], axis=1).max()
    assert moved > 4.0, "the mission should fly at least one leg"
    err = np.linalg.norm(r.pos_m[flying] - r.pos_sp_m[flying], axis=1)
    # Stated tolerance: the position lags its moving setpoint by < 1.5 m, RMS < 1.0 m at 2-3 m/s.
    assert err.max() < 1.5 and np.sqrt(np.mean(err**2)) < 1.0, (err.max(), np.sqrt(np.mean(err**2)))
    tilt = np.degrees(np.arccos(np.cos(r.euler_rad[:, 0]) * np.cos(r.euler_rad[:, 1])))
    assert tilt.max() < 45.5


def test_custom_octo_layout_hovers():
    rotors = [{"x": 0.3 * math.cos(k * math.pi / 4), "y": 0.3 * math.sin(k * math.pi / 4), "spin": 1 if k % 2 else -1}
              for k in range(8)]
    airframes = {"octo": {"rotors": rotors, "mass_kg": 3.0, "inertia_kgm2": [0.03, 0.03, 0.05], "k_thrust": 8.54858e-6,
                          "k_moment": 0.06, "k_moment_alloc": 0.05, "tau_up_s": 0.0125, "tau_down_s": 0.025,
                          "w_max_rad_s": 1500.0, "cmd_slope_rad_s": 1500.0, "cmd_offset_rad_s": 100.0,
                          "axial_zero_speed_ms": 25.0, "rotor_drag_coef": 8.06428e-4, "body_drag_coef": 0.05}}
    res = simulate_dataset(merged(QUICK_SIM, CALM), airframes, airframe="octo", flights=1, fault_motor=0)
    r = res[0]
    assert r.n_motors == 8
    settled = r.t_s >= r.spec.mission_start_s
    assert np.abs(r.pos_m[settled, 2] + 2.0).max() < 0.2


def _files(d):
    return {p.name: p.read_bytes() for p in sorted(d.iterdir())}


def test_same_seed_identical_files_and_different_seed_differs(tmp_path, quick_sim):
    a = write_dataset(simulate_dataset(quick_sim, flights=2), tmp_path / "a")
    write_dataset(simulate_dataset(quick_sim, flights=2), tmp_path / "b")
    write_dataset(simulate_dataset(quick_sim, flights=2, seed=8), tmp_path / "c")
    assert _files(tmp_path / "a") == _files(tmp_path / "b")
    fa, fc = _files(tmp_path / "a"), _files(tmp_path / "c")
    assert fa["sim-7-1.csv"] != fc["sim-8-1.csv"]
    assert list(a.columns[:8]) == ["flight_id", "source", "airframe", "n_motors", "fault_motor", "fault_onset_s",
                                   "fault_severity", "split"]


def test_severity_one_equals_healthy(quick_sim):
    healthy = simulate_dataset(quick_sim, flights=1, fault_motor=0)[0]
    full = simulate_dataset(quick_sim, flights=1, fault_motor=3, severity=1.0)[0]
    np.testing.assert_array_equal(healthy.rates_rad_s, full.rates_rad_s)
    np.testing.assert_array_equal(healthy.rates_sp_rad_s, full.rates_sp_rad_s)


def test_partial_fault_is_milder_than_stop(quick_sim):
    stop = simulate_dataset(merged(quick_sim, CALM), flights=1, fault_motor=1, severity=0.0)[0]
    half = simulate_dataset(merged(quick_sim, CALM), flights=1, fault_motor=1, severity=0.5)[0]
    assert 0 < _early_delta(half)[0] < _early_delta(stop)[0]
    assert half.spec.severity == 0.5 and half.manifest_row()["fault_severity"] == 0.5


def test_flight_csv_follows_the_contract(tmp_path, quick_sim):
    import pandas as pd

    m = write_dataset(simulate_dataset(quick_sim, flights=2), tmp_path)
    df = pd.read_csv(tmp_path / m.loc[1, "file"])
    assert list(df.columns) == ["t", "roll_rate", "pitch_rate", "yaw_rate", "roll_rate_sp", "pitch_rate_sp",
                                "yaw_rate_sp", "label"]
    np.testing.assert_allclose(np.diff(df["t"]), 0.02, atol=1e-9)
    onset = m.loc[1, "fault_onset_s"]
    assert (df.loc[df["t"] < onset, "label"] == 0).all() and (df.loc[df["t"] >= onset, "label"] == 1).all()
    assert m.loc[0, "fault_motor"] == 0 and np.isnan(m.loc[0, "fault_onset_s"])


@pytest.mark.parametrize(
    "kwargs, airframes, name",
    [
        ({"airframe": "octo_foo"}, None, "airframe"),
        ({}, {"typhoon_h480": {"mass_kg": -1.0}}, "airframes.typhoon_h480.mass_kg"),
        ({"flights": 2, "fault_motor": 7}, None, "fault_motor"),
        ({"flights": 2, "fault_motor": -1}, None, "fault_motor"),
        ({"flights": 1, "severity": 1.5}, None, "severity"),
    ],
)
def test_bad_parameters_name_the_parameter(quick_sim, kwargs, airframes, name):
    with pytest.raises(ParamError) as exc:
        simulate_dataset(quick_sim, airframes, **kwargs)
    assert exc.value.name == name
    assert name in str(exc.value)


def test_onset_after_end_is_rejected(quick_sim):
    bad = merged(quick_sim, {"mission": {"onset_s": [10.0, 20.0], "max_duration_s": 8.0}})
    with pytest.raises(ParamError, match=r"simulate\.mission\.onset_s.*after the end"):
        simulate_dataset(bad, flights=1)


def test_unknown_param_key_is_rejected(quick_sim):
    with pytest.raises(ParamError, match=r"simulate\.wind"):
        simulate_dataset(merged(quick_sim, {"wind": {"gusty": 1}}), flights=1)


def test_cli_simulate_and_bad_motor(tmp_path, capsys):
    from pipeline.cli import main

    rc = main(["simulate", "--out", str(tmp_path / "x"), "--flights", "2", "--fault-motor", "9"])
    assert rc == 2
    assert "fault_motor" in capsys.readouterr().err
    assert not (tmp_path / "x" / "manifest.csv").exists()


def _simulate_refused(capsys, out: Path, *argv: str) -> str:
    """``hexfdi simulate --out OUT ARGV`` exits 2 (argparse's exit too) and leaves ``out`` as it
    was (a folder holding only ``keep.txt``); its last stderr line."""
    from pipeline.cli import main

    out.mkdir()
    (out / "keep.txt").write_text("mine")
    try:
        rc = main(["simulate", "--out", str(out), "--flights", "2", *argv])
    except SystemExit as exc:
        rc = exc.code
    assert rc == 2
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return err.strip().splitlines()[-1]


def _params_file(tmp_path: Path, simulate: dict, airframes: dict | None = None) -> Path:
    import yaml

    p = tmp_path / "params.yaml"
    p.write_text(yaml.safe_dump({"simulate": {**QUICK_SIM, "format": "csv", **simulate},
                                 **({"airframes": airframes} if airframes else {})}))
    return p


def test_cli_simulate_unknown_airframe_lists_the_known_ones(tmp_path, capsys):
    line = _simulate_refused(capsys, tmp_path / "x", "--airframe", "hexa_big")
    assert line == "hexfdi simulate: error: parameter airframe: unknown airframe 'hexa_big' (known: ['quad_x', " \
                   "'typhoon_h480'])"
    octo = {"layout": "octo_x", "mass_kg": 3.0}
    params = _params_file(tmp_path, {"airframe": "hexa_big"}, {"octo": octo})
    line = _simulate_refused(capsys, tmp_path / "y", "--params", str(params))
    assert "unknown airframe 'hexa_big' (known: ['octo', 'quad_x', 'typhoon_h480'])" in line, line


def test_cli_simulate_bad_format_lists_the_known_ones(tmp_path, capsys):
    line = _simulate_refused(capsys, tmp_path / "x", "--format", "parquet")
    assert line == "hexfdi simulate: error: argument --format: invalid choice: 'parquet' (choose from 'csv', 'ulog')"
    line = _simulate_refused(capsys, tmp_path / "y", "--format", "ULog")
    assert "invalid choice: 'ULog' (choose from 'csv', 'ulog')" in line
    params = _params_file(tmp_path, {"format": "parquet"})
    line = _simulate_refused(capsys, tmp_path / "z", "--params", str(params))
    assert line == "hexfdi simulate: error: simulate.format must be csv or ulog, got 'parquet'"


# ------------------------------------------------------------------------ domain randomisation
DOMAIN = {"mass_scale": [0.85, 1.15], "inertia_scale": [0.8, 1.2], "k_thrust_scale": [0.9, 1.1],
          "k_moment_scale": [0.9, 1.1], "motor_tau_scale": [0.8, 1.5], "rotor_spread": 0.05,
          "gyro_noise_scale": [0.5, 1.5], "gyro_bias_scale": [0.0001, 1.5], "gyro_cutoff_scale": [0.7, 1.3],
          "rate_gain_scale": [0.8, 1.2], "wind_scale": [0.5, 1.3], "gust_scale": [0.5, 1.3],
          "control_latency_s": [0.0, 0.008], "log_latency_s": [0.0, 0.008], "topic_rate_hz": [20.0, 60.0],
          "log_noise_rad_s": [0.0, 0.6]}


def test_domain_draws_honour_their_ranges_and_spread_over_them():
    from pipeline.sim.config import sim_config_from_params
    from pipeline.sim.scenario import draw_domain

    cfg = sim_config_from_params({"domain": DOMAIN})
    draws = [draw_domain(7, i, 6, cfg) for i in range(400)]
    for name in ("mass_scale", "k_thrust_scale", "k_moment_scale", "motor_tau_scale", "gyro_noise_scale",
                 "gyro_bias_scale", "gyro_cutoff_scale", "rate_gain_scale", "wind_scale", "gust_scale",
                 "topic_rate_hz", "log_noise_rad_s"):
        lo, hi = DOMAIN[name]
        v = np.array([getattr(d, name) for d in draws])
        assert v.min() >= lo and v.max() <= hi, name
        # uniform: the draws cover the range (each tenth of it holds some)
        assert len(np.unique(np.floor((v - lo) / (hi - lo) * 10))) >= 9, name
    inertia = np.array([d.inertia_scale for d in draws])
    assert inertia.shape == (400, 3) and inertia.min() >= 0.8 and inertia.max() <= 1.2
    assert np.corrcoef(inertia[:, 0], inertia[:, 1])[0, 1] < 0.2            # drawn per axis
    rotors = np.array([d.rotor_scale for d in draws])
    assert rotors.shape == (400, 6) and rotors.min() >= 0.95 and rotors.max() <= 1.05
    lat = np.array([d.control_latency_steps for d in draws])
    assert set(lat) == {0, 1, 2}                                              # 0..8 ms at 250 Hz
    assert set(d.log_latency_steps for d in draws) == {0, 1, 2}
    phases = np.array([d.topic_phase for d in draws])
    assert phases.min() >= 0.0 and phases.max() < 1.0 and np.corrcoef(phases.T)[0, 1] < 0.2
    # same seed, same draws; another seed, others
    assert draws[:5] == [draw_domain(7, i, 6, cfg) for i in range(5)]
    assert draws[0] != draw_domain(8, 0, 6, cfg)


def test_randomised_flights_are_reproducible_and_differ_from_the_nominal(quick_sim):
    from pipeline.sim.dataset import simulate_dataset

    nominal = simulate_dataset(quick_sim, None, flights=2, progress=False)
    assert all("domain_mass_scale" not in r.manifest_row() for r in nominal)
    sim = merged(quick_sim, {"domain": DOMAIN})
    a = simulate_dataset(sim, None, flights=2, progress=False)
    b = simulate_dataset(sim, None, flights=2, progress=False)
    for x, y, n in zip(a, b, nominal):
        np.testing.assert_array_equal(x.rates_rad_s, y.rates_rad_s)
        assert repr(x.manifest_row()) == repr(y.manifest_row())   # (NaN != NaN, repr is exact)
        assert x.spec.mission == n.spec.mission and x.spec.onset_s == n.spec.onset_s   # same scenario
        m = min(len(x.t_s), len(n.t_s))
        assert not np.array_equal(x.rates_rad_s[:m], n.rates_rad_s[:m])           # another vehicle
        assert x.manifest_row()["domain_mass_scale"] == x.spec.domain.mass_scale


def test_slow_topics_are_held_on_the_log_grid(quick_sim):
    """A topic published below the 50 Hz log rate repeats its samples on the grid, the share of fresh
    rows is its rate / 50 Hz, and every held value is an earlier row's (nothing from the future)."""
    from pipeline.sim.dataset import simulate_dataset
    from pipeline.sim.simulator import topic_hold

    x = np.arange(500, dtype=float)[:, None]
    for rate, phase in ((31.25, 0.3), (20.0, 0.0), (49.0, 0.9)):
        held = topic_hold(x, 50.0, rate, phase)[:, 0]
        assert np.all(held <= x[:, 0]) and np.all(np.diff(held) >= 0)
        assert abs(len(np.unique(held)) / 500 - rate / 50.0) < 0.01
    assert topic_hold(x, 50.0, 60.0, 0.5) is x
    sim = merged(quick_sim, {"domain": {"topic_rate_hz": [25.0, 25.0]}})
    r = simulate_dataset(sim, None, flights=1, progress=False)[0]
    nominal = simulate_dataset(quick_sim, None, flights=1, progress=False)[0]
    for got in (r.rates_rad_s, r.rates_sp_rad_s):
        fresh = np.mean(np.any(np.diff(got, axis=0) != 0, axis=1))
        assert 0.45 < fresh < 0.55                      # 25 Hz on the 50 Hz grid: every other row new
    assert r.manifest_row()["domain_topic_rate_hz"] == 25.0
    assert np.isin(r.rates_rad_s, nominal.rates_rad_s).all()     # the same flight, only held


def test_logged_rate_noise_is_white_with_the_drawn_std_and_spares_the_setpoints(quick_sim):
    from pipeline.sim.dataset import simulate_dataset

    nominal = simulate_dataset(quick_sim, None, flights=1, progress=False)[0]
    noisy = simulate_dataset(merged(quick_sim, {"domain": {"log_noise_rad_s": [0.3, 0.3]}}), None, flights=1,
                             progress=False)[0]
    added = noisy.rates_rad_s.astype(np.float64) - nominal.rates_rad_s
    assert abs(added.std() - 0.3) < 0.02 and abs(added.mean()) < 0.03
    assert abs(np.corrcoef(added[1:, 0], added[:-1, 0])[0, 1]) < 0.1              # white
    np.testing.assert_array_equal(noisy.rates_sp_rad_s, nominal.rates_sp_rad_s)   # the setpoint topic is clean
    assert noisy.manifest_row()["domain_log_noise_rad_s"] == 0.3
    again = simulate_dataset(merged(quick_sim, {"domain": {"log_noise_rad_s": [0.3, 0.3]}}), None, flights=1,
                             progress=False)[0]
    np.testing.assert_array_equal(again.rates_rad_s, noisy.rates_rad_s)


@pytest.mark.parametrize("key, value", [("mass_scale", [1.2, 1.1]), ("mass_scale", [0.0, 1.0]),
                                        ("rotor_spread", 1.0), ("control_latency_s", [0.0, 0.5]),
                                        ("topic_rate_hz", [0.5, 30.0]), ("topic_rate_hz", [40.0, 20.0]),
                                        ("log_noise_rad_s", [-0.1, 0.2]),
                                        ("nonsense", [1, 1])])
def test_bad_domain_params_name_the_key(key, value):
    from pipeline.sim.config import sim_config_from_params

    with pytest.raises(ParamError, match=f"simulate.domain"):
        sim_config_from_params({"domain": {key: value}})
