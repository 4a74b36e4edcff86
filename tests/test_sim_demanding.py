"""Demanding healthy flight in the simulator: manual modes, survey missions, landing, logs that
start in flight, and the slow changes (battery sag, payload, rotor wear, vibration), each seen in
the physics of short flights."""

from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest
import yaml

from pipeline.common.errors import ParamError
from pipeline.sim import manual_modes as M
from pipeline.sim import pilot
from pipeline.sim.airframes import airframe_from_params
from pipeline.sim.config import sim_config_from_params
from pipeline.sim.scenario import draw_spec, make_tracks
from pipeline.sim.simulator import simulate_flights

with open("params.yaml") as f:
    PARAMS = yaml.safe_load(f)
AF = airframe_from_params("typhoon_h480", PARAMS["airframes"])


def _sim_block(mission: str, **mission_kw) -> dict:
    """The default simulate block, one mission, no domain randomisation (a nominal vehicle)."""
    sim = copy.deepcopy(PARAMS["simulate"])
    sim.pop("domain", None)
    sim["mission"].update({"weights": {mission: 1.0}, "onset_s": [8.0, 8.0], "post_fault_s": 4.0,
                           "max_duration_s": 700.0}, **mission_kw)
    return sim


def _fly(sim: dict, n: int = 1, seed: int = 11):
    cfg = sim_config_from_params(sim)
    specs = [draw_spec(seed, i, 0, AF.n_motors, cfg) for i in range(n)]
    return simulate_flights(specs, AF, cfg, progress=False), cfg


def _with_drift(sim: dict, **drift) -> dict:
    sim = copy.deepcopy(sim)
    sim["drift"] = drift
    return sim


def _flights() -> dict[str, dict]:
    """The single demanding flights the tests below read, by name, each its own simulate block."""
    hover = _sim_block("hover", onset_s=[20.0, 20.0])
    vibration = _sim_block("manual_position", manoeuvre_weights={"climb": 1.0, "hover": 1.0},
                           stick_amplitude=[1.0, 1.0])
    vibration["domain"] = {"log_noise_rad_s": [0.3, 0.3]}
    vibration["drift"] = {"vibration_exponent": [3.0, 3.0]}
    return {
        "yaw_spin": _sim_block("manual_position", manoeuvre_weights={"yaw_spin": 1.0}, stick_amplitude=[1.0, 1.0]),
        "stabilized_roll": _sim_block("manual_stabilized", manoeuvre_weights={"roll_snap": 1.0},
                                      stick_amplitude=[1.0, 1.0]),
        "acro_roll": _sim_block("manual_acro", manoeuvre_weights={"roll_snap": 1.0}, stick_amplitude=[1.0, 1.0]),
        "calm": _with_drift(hover, battery_sag=[0.0, 0.0]),
        # 20 % sag from a 30 % charge, empty in 15 s
        "sag": _with_drift(hover, battery_sag=[0.2, 0.2], start_charge=[0.3, 0.3], endurance_s=[15.0, 15.0]),
        "payload": _with_drift(hover, payload_event_probability=1.0, payload_event_kg=[0.4, 0.4]),
        "wear": _with_drift(hover, rotor_wear_probability=1.0, rotor_wear=[0.05, 0.05], rotor_wear_ramp_s=[1.0, 1.0]),
        "vibration": vibration,
    }


@pytest.fixture(scope="module")
def flown() -> dict:
    """:func:`_flights` (seed 11, flight 0 of each block) flown together in one batch: each flight's
    tracks from its own block, the loop's settings the default's (a batch of several flights costs
    about what its longest flight costs alone)."""
    cfgs = {name: sim_config_from_params(sim) for name, sim in _flights().items()}
    specs = [draw_spec(11, 0, 0, AF.n_motors, cfg) for cfg in cfgs.values()]
    loop = sim_config_from_params(_sim_block("hover"))
    res = simulate_flights(specs, AF, loop, progress=False, batch_sizes=[len(specs)], track_cfgs=list(cfgs.values()))
    return dict(zip(cfgs, res))


def _mission_rows(r):
    return r.t_s >= r.spec.mission_start_s + 0.5


def test_position_mode_yaw_spin_holds_the_yaw_rate_limit(flown):
    r = flown["yaw_spin"]
    yaw = r.rates_rad_s[_mission_rows(r), 2]
    held = M.held_yaw_rate_rad_s()                      # min(MPC_MAN_Y_MAX, MC_YAWRATE_MAX) = 150 deg/s
    assert held == pytest.approx(math.radians(150.0))
    assert np.max(np.abs(yaw)) == pytest.approx(held, rel=0.1)
    assert (r.label == 0).all() and r.end_reason == "post_fault_elapsed"
    plan = json.loads(r.manifest_row()["manoeuvres"])
    assert plan and all(k == "yaw_spin" for _, k, _ in plan)


def test_stabilized_full_roll_stick_tilts_to_the_manual_tilt_limit(flown):
    r = flown["stabilized_roll"]
    roll = r.euler_rad[_mission_rows(r), 0]
    assert np.max(np.abs(roll)) == pytest.approx(math.radians(35.0), abs=math.radians(4.0))   # MPC_MAN_TILT_MAX
    assert np.min(-r.pos_m[_mission_rows(r), 2]) > 1.0                   # the pilot holds the altitude


def test_acro_roll_snap_commands_the_acro_rate_and_the_pilot_levels(flown):
    r = flown["acro_roll"]
    rows = _mission_rows(r)
    p = np.abs(r.rates_sp_rad_s[rows, 0])
    # full stick gives MC_ACRO_R_MAX (100 deg/s); the pilot's levelling takes a little off
    assert math.radians(70.0) < p.max() <= math.radians(100.0) + 1e-6
    roll = np.abs(r.euler_rad[rows, 0])
    assert np.median(roll) < math.radians(20.0) and roll.max() < math.radians(70.0)  # levelled between snaps
    assert r.end_reason == "post_fault_elapsed"                         # no crash


def test_survey_is_long_fast_and_deterministic():
    sim = _sim_block("survey", survey_speed_ms=[10.0, 10.0], onset_s=[600.0, 600.0])
    cfg = sim_config_from_params(sim)
    spec = draw_spec(3, 0, 0, AF.n_motors, cfg)
    tr = make_tracks(spec, cfg, spec.end_s)
    speed = np.linalg.norm(tr.vel_ff_ms[:, :2], axis=1)
    assert spec.end_s > 600.0
    assert speed.max() == pytest.approx(10.0, rel=1e-6)
    assert (speed > 9.9).mean() > 0.15                                  # cruising along the lines
    stride = int(cfg.timing.rate_loop_hz)                               # speed change over 1 s
    acc = np.abs(speed[stride:] - speed[:-stride])
    assert acc.max() < 3.0 * 1.2                                        # ramps at MPC_ACC_HOR (3 m/s^2)
    tr2 = make_tracks(draw_spec(3, 0, 0, AF.n_motors, cfg), cfg, spec.end_s)
    np.testing.assert_array_equal(tr.pos_sp_m, tr2.pos_sp_m)


def test_long_manual_flight_has_many_manoeuvres_healthy_labels_and_is_deterministic():
    sim = _sim_block("manual_position", onset_s=[120.0, 120.0])
    cfg = sim_config_from_params(sim)
    spec = draw_spec(5, 1, 0, AF.n_motors, cfg)
    tr = make_tracks(spec, cfg, spec.end_s)
    kinds = {mv.kind for mv in tr.manoeuvres}
    assert len(tr.manoeuvres) > 20 and len(kinds) >= 5
    assert tr.manoeuvres[-1].start_s + tr.manoeuvres[-1].duration_s >= spec.end_s - 5.0
    assert make_tracks(spec, cfg, spec.end_s).manoeuvres == tr.manoeuvres
    assert pilot.manoeuvre_at(pilot.plan_json(tr.manoeuvres), tr.manoeuvres[3].start_s + 0.01) == tr.manoeuvres[3].kind


def test_landing_ends_on_the_ground_and_logs_can_start_in_flight():
    sim = _sim_block("hover", land_at_end=True, log_start_fraction=1.0, log_start_s=[3.0, 3.0])
    (r,), _ = _fly(sim)
    row = r.manifest_row()
    assert r.end_reason == "landed"
    assert -r.pos_m[-1, 2] < 0.05 and abs(r.vel_ms[-1, 2]) < 1.0          # touched down at the land speed
    assert r.t_s[0] == pytest.approx(r.liftoff_s + 3.0, abs=0.03) and row["log_start_s"] == r.t_s[0]
    assert row["land_s"] < r.t_s[-1]


def test_battery_sag_payload_and_rotor_wear_show_in_the_motor_commands(flown):
    r0 = flown["calm"]
    rows = lambda r, a, b: (r.t_s > a) & (r.t_s < b)
    # battery: 20 % sag from a 30 % charge, empty in 15 s -> thrust constant 0.86 -> 0.8
    sag = flown["sag"]
    w = lambda r, sel: r.rotor_w_rad_s[sel].mean()
    late = rows(sag, 20.0, 24.0)
    assert w(sag, late) / w(r0, late) == pytest.approx(1 / math.sqrt(0.8), rel=0.02)   # F = kT w^2
    assert sag.manifest_row()["drift_battery_sag"] == 0.2
    # payload: 0.4 kg picked up during the mission part
    pay = flown["payload"]
    row = pay.manifest_row()
    t_pay, kg = row["drift_payload_s"], row["drift_payload_kg"]
    assert abs(kg) == pytest.approx(0.4)
    before, after = rows(pay, t_pay - 2.0, t_pay - 0.1), rows(pay, t_pay + 2.0, t_pay + 4.0)
    m0 = AF.mass_kg + pay.spec.payload_kg + (0.4 if kg < 0 else 0.0)
    ratio = math.sqrt((m0 + kg) / m0)
    if after.any() and before.any():
        assert w(pay, after) / w(pay, before) == pytest.approx(ratio, rel=0.02)
    # rotor wear: the worn rotor is commanded faster than its twin across the hexa
    wear = flown["wear"]
    row = wear.manifest_row()
    i = row["drift_rotor_wear_motor"] - 1
    sel = rows(wear, row["drift_rotor_wear_s"] + 2.0, wear.t_s[-1])
    if sel.sum() > 10:
        share = wear.rotor_w_rad_s[sel, i].mean() / wear.rotor_w_rad_s[sel].mean()
        share0 = r0.rotor_w_rad_s[sel, i].mean() / r0.rotor_w_rad_s[sel].mean()
        assert share > share0 + 0.005
    assert (wear.label == 0).all()


def test_vibration_noise_grows_with_thrust(flown):
    r = flown["vibration"]
    thrust = r.u.mean(axis=1)
    noisy = np.abs(np.diff(r.rates_rad_s[:, 0]))
    hi, lo = thrust[1:] > np.quantile(thrust, 0.9), thrust[1:] < np.quantile(thrust, 0.3)
    assert noisy[hi].mean() > 1.2 * noisy[lo].mean()


@pytest.mark.parametrize("key,value", [
    ("mission.weights", {"acrobatics": 1.0}),
    ("mission.manoeuvre_weights", {"loop_the_loop": 1.0}),
    ("mission.stick_amplitude", [0.0, 1.0]),
    ("mission.log_start_fraction", 1.5),
    ("drift.battery_sag", [0.0, 0.9]),
    ("drift.payload_event_probability", -0.1),
    ("drift.endurance_s", [0.0, 10.0]),
])
def test_bad_demanding_params_are_refused_by_name(key, value):
    sim = copy.deepcopy(PARAMS["simulate"])
    section, name = key.split(".")
    sim.setdefault(section, {})[name] = value
    with pytest.raises(ParamError, match=f"simulate.{section}.{name}"):
        sim_config_from_params(sim)


def test_length_sorted_batches_keep_flight_order_and_are_deterministic():
    from pipeline.sim.dataset import simulate_dataset

    sim = _sim_block("hover", onset_s=[2.0, 6.0], post_fault_s=0.5)
    a = simulate_dataset(sim, PARAMS["airframes"], flights=5, seed=9, fault_motor=0, progress=False, batches=2)
    b = simulate_dataset(sim, PARAMS["airframes"], flights=5, seed=9, fault_motor=0, progress=False, batches=2)
    assert [r.spec.flight_id for r in a] == [f"sim-9-{i}" for i in range(5)]
    assert len({round(r.spec.end_s, 3) for r in a}) == 5                 # lengths differ, so the sort matters
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.rates_rad_s, y.rates_rad_s)
    with pytest.raises(ParamError, match="batches"):
        simulate_dataset(sim, PARAMS["airframes"], flights=2, seed=9, fault_motor=0, progress=False, batches=0)


def test_acro_fast_path_equals_px4_mapping():
    rng = np.random.default_rng(4)
    sticks, euler = rng.uniform(-1, 1, (50, 4)), rng.uniform(-0.8, 0.8, (50, 3))
    fast = pilot.acro_rates(sticks, euler, 3.0, M.DEFAULT_PARAMS)
    s = sticks[:, :3].copy()
    rmax = M.DEFAULT_PARAMS.acro_rate_max_rad_s
    s[:, 0] -= 3.0 * euler[:, 0] / rmax[0]
    s[:, 1] += 3.0 * euler[:, 1] / rmax[1]
    np.testing.assert_allclose(fast, M.acro_rate_setpoint(np.clip(s, -1, 1)), rtol=0, atol=1e-12)


def test_a_flight_does_not_depend_on_the_flights_of_its_batch():
    sim = _sim_block("manual_position", onset_s=[4.0, 4.0])
    cfg = sim_config_from_params(sim)
    short = draw_spec(21, 0, 0, AF.n_motors, cfg)
    cfg_long = sim_config_from_params({**sim, "mission": {**sim["mission"], "onset_s": [8.0, 8.0]}})
    long = draw_spec(21, 1, 0, AF.n_motors, cfg_long)
    alone = simulate_flights([short], AF, cfg, progress=False)[0]
    together = simulate_flights([short, long], AF, cfg, progress=False)[0]
    np.testing.assert_array_equal(alone.rates_rad_s, together.rates_rad_s)
    assert alone.manifest_row()["manoeuvres"] == together.manifest_row()["manoeuvres"]


def test_track_settings_are_one_per_flight(flown):
    """Each flight of the shared batch flew its own block's tracks (the manoeuvres its mission
    weights ask for), and a list of track settings of another length is refused before anything
    is flown."""
    assert {k for _, k, _ in json.loads(flown["yaw_spin"].manifest_row()["manoeuvres"])} == {"yaw_spin"}
    assert flown["calm"].spec.mission == "hover" and flown["acro_roll"].spec.mission == "manual_acro"
    cfg = sim_config_from_params(_sim_block("hover"))
    with pytest.raises(ValueError, match="2 track settings for 1 flights"):
        simulate_flights([draw_spec(11, 0, 0, AF.n_motors, cfg)], AF, cfg, track_cfgs=[cfg, cfg])
