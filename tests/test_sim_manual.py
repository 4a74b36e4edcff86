"""Manual-mode stick mapping (pipeline/sim/manual_modes.py) against PX4's own formulas, computed by
hand, and the stick generator (pipeline/sim/sticks.py).

PX4 sources (PX4-Autopilot): src/lib/mathlib/math/Functions.hpp (expo, superexpo, deadzone,
expo_deadzone), src/modules/mc_rate_control/MulticopterRateControl.cpp (Acro),
src/modules/mc_att_control/mc_att_control_main.cpp generate_attitude_setpoint (Stabilized),
src/modules/flight_mode_manager/tasks/Utility/{Sticks,StickYaw}.cpp and
tasks/Manual{Altitude,Position}/*.cpp (Altitude / Position), and the params files for defaults.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.common.errors import ParamError
from pipeline.sim import manual_modes as M
from pipeline.sim import sticks as S

DEG = math.pi / 180.0


# -- stick shaping: Functions.hpp --------------------------------------------------------------


@pytest.mark.parametrize(
    "x, e, want",
    [
        # expo(x, e) = (1 - e) x + e x^3          (Functions.hpp, math::expo)
        (0.5, 0.6, 0.4 * 0.5 + 0.6 * 0.125),  # 0.2 + 0.075 = 0.275
        (-0.8, 0.3, 0.7 * -0.8 + 0.3 * -0.512),  # -0.56 - 0.1536 = -0.7136
        (0.2, 0.0, 0.2),  # e = 0: linear
        (0.2, 1.0, 0.008),  # e = 1: cubic, 0.2^3
        (1.0, 0.69, 1.0),  # full stick stays full
        (-1.0, 0.6, -1.0),
    ],
)
def test_expo_matches_px4(x, e, want):
    assert M.expo(x, e) == pytest.approx(want, abs=1e-12)


@pytest.mark.parametrize(
    "x, e, g, want",
    [
        # superexpo(x, e, g) = expo(x, e) (1 - g) / (1 - |x| g), g clamped to 0.99 (math::superexpo)
        # expo(0.5, 0.69) = 0.31*0.5 + 0.69*0.125 = 0.24125; * 0.3 / (1 - 0.35) = 0.11134615...
        (0.5, 0.69, 0.7, 0.24125 * 0.3 / 0.65),
        # expo(-0.3, 0) = -0.3; * 0.5 / (1 - 0.15) = -0.17647...
        (-0.3, 0.0, 0.5, -0.3 * 0.5 / 0.85),
        # g = 0 is plain expo
        (0.5, 0.6, 0.0, 0.275),
        # g 0.995 -> 0.99: 0.5 * 0.01 / (1 - 0.495) = 0.0099009...
        (0.5, 0.0, 0.995, 0.5 * 0.01 / 0.505),
        (1.0, 0.69, 0.7, 1.0),  # full stick is full for every e, g
        (-1.0, 0.3, 0.9, -1.0),
    ],
)
def test_superexpo_matches_px4(x, e, g, want):
    assert M.superexpo(x, e, g) == pytest.approx(want, abs=1e-12)


@pytest.mark.parametrize(
    "x, dz, want",
    [
        # deadzone(x, dz) = (x - sign(x) dz) / (1 - dz) where |x| > dz, else 0 (math::deadzone)
        (0.55, 0.1, 0.45 / 0.9),  # 0.5
        (-0.55, 0.1, -0.5),
        (0.1, 0.1, 0.0),  # the edge is inside: |x| > dz is strict
        (0.05, 0.1, 0.0),
        (1.0, 0.1, 1.0),
        (0.75, 0.5, 0.25 / 0.5),  # 0.5
        (0.3, 0.0, 0.3),  # no deadzone: identity
    ],
)
def test_deadzone_matches_px4(x, dz, want):
    assert M.deadzone(x, dz) == pytest.approx(want, abs=1e-12)


def test_expo_deadzone_is_expo_of_deadzone():
    # expo_deadzone(x, e, dz) = expo(deadzone(x, dz), e): 0.55 -> 0.5 -> 0.4*0.5 + 0.6*0.125
    assert M.expo_deadzone(0.55, 0.6, 0.1) == pytest.approx(0.275, abs=1e-12)
    assert M.expo_deadzone(-1.0, 0.6, 0.1) == pytest.approx(-1.0)
    x = np.linspace(-1, 1, 41)
    np.testing.assert_allclose(M.expo_deadzone(x, 0.3, 0.2), M.expo(M.deadzone(x, 0.2), 0.3))
    assert M.expo(np.zeros((2, 3)), 0.5).shape == (2, 3)


def test_shaping_rejects_bad_input():
    with pytest.raises(ParamError, match="\\[-1, 1\\]"):
        M.expo(1.5, 0.5)
    with pytest.raises(ValueError, match="finite"):
        M.deadzone(np.nan, 0.1)
    with pytest.raises(ParamError, match="e"):
        M.expo(0.5, 1.2)
    with pytest.raises(ParamError, match="g"):
        M.superexpo(0.5, 0.5, 1.0)
    with pytest.raises(ParamError, match="dz"):
        M.deadzone(0.5, -0.1)


def test_alpha_filter_is_px4s():
    # AlphaFilter: alpha = dt / (tau + dt), y_k = y_{k-1} + alpha (x_k - y_{k-1}), y_-1 = 0
    dt, tau = 0.004, 0.08
    a = dt / (tau + dt)
    y = M.alpha_filter(np.ones(3), dt, tau)
    np.testing.assert_allclose(y, [a, a + a * (1 - a), 1 - (1 - a) ** 3])
    np.testing.assert_array_equal(M.alpha_filter([0.3, -0.2], dt, 0.0), [0.3, -0.2])  # tau 0: off


# -- Acro: MulticopterRateControl ----------------------------------------------------------------


def test_acro_full_stick_equals_rate_limits():
    # man_rate_sp = {superexpo(roll), superexpo(-pitch), superexpo(yaw)} * radians(MC_ACRO_*_MAX)
    for p in (M.DEFAULT_PARAMS, M.Px4ManualParams.legacy_acro()):
        r = M.acro_rate_setpoint([1.0, 1.0, 1.0, 0.0], p)
        np.testing.assert_allclose(r, [p.MC_ACRO_R_MAX * DEG, -p.MC_ACRO_P_MAX * DEG, p.MC_ACRO_Y_MAX * DEG])
        r = M.acro_rate_setpoint([-1.0, -1.0, -1.0, 0.0], p)
        np.testing.assert_allclose(r, [-p.MC_ACRO_R_MAX * DEG, p.MC_ACRO_P_MAX * DEG, -p.MC_ACRO_Y_MAX * DEG])
    d = M.DEFAULT_PARAMS  # PX4 >= v1.15: 100 deg/s on every axis, no expo
    np.testing.assert_allclose(M.acro_rate_setpoint([1, -1, 1, 0], d), np.radians([100, 100, 100]))


def test_acro_partial_stick_uses_superexpo():
    p = M.Px4ManualParams.legacy_acro()  # 720/720/540 deg/s, expo 0.69, superexpo 0.7
    r = M.acro_rate_setpoint([[0.5, 0.0, -0.5, 0.3]], p)
    half = 0.24125 * 0.3 / 0.65  # superexpo(0.5, 0.69, 0.7), see above
    np.testing.assert_allclose(r, [[half * 720 * DEG, 0.0, -half * 540 * DEG]])
    assert M.acro_rate_setpoint(np.zeros((5, 7, 4))).shape == (5, 7, 3)
    assert M.acro_rate_setpoint([0.2, 0.1, 0.0]).shape == (3,)  # throttle may be left out
    np.testing.assert_allclose(M.acro_thrust([-1.0, 0.0, 1.0]), [0.0, 0.5, 1.0])  # (t + 1) / 2


def test_acro_rejects_bad_sticks():
    with pytest.raises(ParamError, match="last axis"):
        M.acro_rate_setpoint([0.1, 0.2])
    with pytest.raises(ParamError, match="\\[-1, 1\\]"):
        M.acro_rate_setpoint([1.2, 0, 0, 0])


# -- Stabilized: mc_att_control generate_attitude_setpoint ---------------------------------------


def test_stabilized_full_stick_tilt_is_man_tilt_max():
    p = M.DEFAULT_PARAMS
    tmax = p.MPC_MAN_TILT_MAX * DEG  # 35 deg
    sp = M.stabilized_setpoint([[1, 0, 0, 0], [-1, 0, 0, 0], [0, 1, 0, 0], [0, -1, 0, 0], [1, 1, 0, 0]])
    np.testing.assert_allclose(sp.tilt_rad, tmax)  # the diagonal too: |v| limited to tilt_max
    np.testing.assert_allclose(sp.roll_rad[:2], [tmax, -tmax])
    # v = (roll tilt_max, -pitch tilt_max): forward stick is nose down
    np.testing.assert_allclose(sp.pitch_rad[2:4], [-tmax, tmax])
    np.testing.assert_allclose(sp.pitch_rad[:2], 0.0, atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(sp.q_tilt, axis=-1), 1.0)
    # AxisAngle(v0, v1, 0): w = cos(|v| / 2), (x, y) = sin(|v| / 2) v / |v|
    np.testing.assert_allclose(sp.q_tilt[0], [math.cos(tmax / 2), math.sin(tmax / 2), 0, 0], atol=1e-15)
    # tilt is linear in the stick (no expo, no deadzone on roll/pitch)
    half = M.stabilized_setpoint([0.5, 0, 0, 0])
    assert float(half.roll_rad) == pytest.approx(0.5 * tmax)
    assert float(M.stabilized_setpoint([0.05, 0, 0, 0]).roll_rad) == pytest.approx(0.05 * tmax)


def test_stabilized_yaw_speed_and_spin_limit():
    p = M.DEFAULT_PARAMS
    sp = M.stabilized_setpoint([[0, 0, 1, 0], [0, 0, -0.05, 0], [0, 0, 0.55, 0]])
    # expo_deadzone(yaw, MPC_YAW_EXPO 0.6, MPC_HOLD_DZ 0.1) * radians(MPC_MAN_Y_MAX 150)
    np.testing.assert_allclose(sp.yawspeed_rad_s, [150 * DEG, 0.0, 0.275 * 150 * DEG])
    assert M.held_yaw_rate_rad_s(p) == pytest.approx(150 * DEG)  # min(MPC_MAN_Y_MAX, MC_YAWRATE_MAX)
    # the Typhoon H480 log's values: MPC_MAN_Y_MAX 200, MC_YAWRATE_MAX 100 -> held at 100 deg/s
    typhoon = M.Px4ManualParams(MPC_MAN_Y_MAX=200.0, MC_YAWRATE_MAX=100.0)
    assert M.held_yaw_rate_rad_s(typhoon) == pytest.approx(100 * DEG)
    np.testing.assert_allclose(p.rate_max_rad_s, np.radians([220, 220, 200]))


def test_stabilized_series_runs_px4s_filters():
    p = M.DEFAULT_PARAMS
    dt = 0.004
    sticks = np.zeros((500, 4))
    sticks[:, 2] = 1.0
    sticks[:, 0] = 1.0
    sp = M.stabilized_setpoint(sticks, p, dt_s=dt)
    a = dt / (p.MPC_MAN_Y_TAU + dt)  # StickYaw's AlphaFilter, tau MPC_MAN_Y_TAU 0.08 s
    assert sp.yawspeed_rad_s[0] == pytest.approx(a * 150 * DEG)
    assert sp.yawspeed_rad_s[-1] == pytest.approx(150 * DEG, rel=1e-6)
    np.testing.assert_allclose(sp.roll_rad, p.MPC_MAN_TILT_MAX * DEG)  # MC_MAN_TILT_TAU 0: no filter
    slow = M.stabilized_setpoint(sticks, M.Px4ManualParams(MC_MAN_TILT_TAU=0.2), dt_s=dt)
    assert slow.roll_rad[0] < 0.1 * p.MPC_MAN_TILT_MAX * DEG < slow.roll_rad[-1]


def test_stabilized_thrust_curve():
    # MPC_THR_CURVE 0: [-1, 0, 1] -> [MPC_MANTHR_MIN 0.08, hover, MPC_THR_MAX 1]
    np.testing.assert_allclose(M.stabilized_thrust([-1, -0.5, 0, 0.5, 1], 0.5), [0.08, 0.29, 0.5, 0.75, 1.0])
    with pytest.raises(ParamError, match="hover_thrust"):
        M.stabilized_thrust(0.0, 0.05)


# -- Position / Altitude: Sticks, FlightTaskManualPosition / ManualAltitude ----------------------


def test_position_mode_deadzone_gives_zero():
    inside = np.array([[0.1, -0.1, 0.1, 0.1], [-0.09, 0.05, 0, -0.1], [0, 0, 0, 0]])  # |s| <= MPC_HOLD_DZ
    np.testing.assert_array_equal(M.position_mode_velocity(inside), 0.0)
    assert np.all(M.manual_yawspeed(inside[:, 2]) == 0.0)


def test_position_mode_full_stick_equals_limits():
    p = M.DEFAULT_PARAMS
    v = M.position_mode_velocity([[0, 1, 0, 0], [1, 0, 0, 0], [0, -1, 0, 0], [0, 0, 0, 1], [0, 0, 0, -1]])
    np.testing.assert_allclose(v, [[10, 0, 0], [0, 10, 0], [-10, 0, 0], [0, 0, -3.0], [0, 0, 1.5]], atol=1e-12)
    # diagonal full stick: limited to unit length, |v| = MPC_VEL_MANUAL
    assert np.linalg.norm(M.position_mode_velocity([1, 1, 0, 0])) == pytest.approx(p.MPC_VEL_MANUAL)
    # partial: expo_deadzone(0.55, 0.6, 0.1) = 0.275 -> 2.75 m/s; throttle 0.55 -> climb 0.275 * 3
    np.testing.assert_allclose(M.position_mode_velocity([0, 0.55, 0, 0.55]), [2.75, 0, -0.825], atol=1e-12)
    # heading pi/2 (east): forward goes east
    np.testing.assert_allclose(M.position_mode_velocity([0, 1, 0, 0], yaw_rad=math.pi / 2), [0, 10, 0], atol=1e-12)


def test_position_mode_limits_from_params():
    capped = M.Px4ManualParams(MPC_VEL_MANUAL=15.0, MPC_XY_VEL_MAX=12.0)  # PX4 caps MPC_VEL_MANUAL
    assert M.position_mode_velocity([0, 1, 0, 0], capped)[0] == pytest.approx(12.0)
    back = M.Px4ManualParams(MPC_VEL_MAN_BACK=4.0, MPC_VEL_MAN_SIDE=5.0)
    np.testing.assert_allclose(M.position_mode_velocity([[0, -1, 0, 0], [0, 1, 0, 0], [1, 0, 0, 0]], back),
                               [[-4, 0, 0], [10, 0, 0], [0, 5, 0]], atol=1e-12)


def test_params_validation_and_legacy():
    with pytest.raises(ParamError, match="MC_ACRO_EXPO"):
        M.Px4ManualParams(MC_ACRO_EXPO=1.5)
    with pytest.raises(ValueError, match="MPC_Z_VEL_MAX_UP"):
        M.Px4ManualParams(MPC_Z_VEL_MAX_UP=0.0)
    with pytest.raises(ParamError, match="finite"):
        M.Px4ManualParams(MPC_MAN_Y_MAX=float("nan"))
    legacy = M.Px4ManualParams.legacy_acro(MC_ACRO_Y_MAX=360.0)
    assert (legacy.MC_ACRO_R_MAX, legacy.MC_ACRO_Y_MAX, legacy.MC_ACRO_SUPEXPO) == (720.0, 360.0, 0.7)


# -- stick-input generator -----------------------------------------------------------------------


@pytest.mark.parametrize("kind", S.STICK_KINDS)
def test_profiles_bounded_and_sized(kind):
    a = S.stick_profile(kind, 10.0, 50.0, np.random.default_rng(5), noise_std=0.05)
    assert a.shape == (500, 4)
    assert np.all(np.isfinite(a)) and np.all(np.abs(a) <= 1.0)
    assert np.all(a[0] == pytest.approx(0.0, abs=0.2))  # starts about centred
    for mapping in (M.acro_rate_setpoint, M.position_mode_velocity):
        mapping(a)  # every profile is a valid stick input


@pytest.mark.parametrize("duration, rate, n", [(2.0, 50.0, 100), (1.5, 250.0, 375), (0.1, 30.0, 3), (1.0, 1.0, 1)])
def test_duration_and_rate_give_sample_count(duration, rate, n):
    assert S.stick_profile("hover", duration, rate, np.random.default_rng(0)).shape == (n, 4)
    assert S.stick_time_s(n, rate)[-1] == pytest.approx((n - 1) / rate)


def test_yaw_spin_holds_full_stick_for_the_stated_time():
    rate, hold = 250.0, 1.5
    a = S.stick_profile("yaw_spin", 3.0, rate, np.random.default_rng(2), hold_s=hold)
    at_stop = np.flatnonzero(np.abs(a[:, 2]) == 1.0)
    assert abs(len(at_stop) - hold * rate) <= 1
    assert np.all(np.diff(at_stop) == 1)  # one unbroken hold
    np.testing.assert_array_equal(a[:, [0, 1, 3]], 0.0)
    # mapped: Acro spins at MC_ACRO_Y_MAX, Stabilized/Position ask for MPC_MAN_Y_MAX
    rates = M.acro_rate_setpoint(a[at_stop])
    np.testing.assert_allclose(np.abs(rates[:, 2]), M.DEFAULT_PARAMS.MC_ACRO_Y_MAX * DEG)
    np.testing.assert_allclose(np.abs(M.manual_yawspeed(a[at_stop, 2])), 150 * DEG)


def test_profiles_are_deterministic_by_seed():
    for kind in ("roll_snap", "yaw_spin", "figure_eight"):
        a = S.stick_profile(kind, 12.0, 100.0, np.random.default_rng(42), noise_std=0.02)
        b = S.stick_profile(kind, 12.0, 100.0, np.random.default_rng(42), noise_std=0.02)
        c = S.stick_profile(kind, 12.0, 100.0, np.random.default_rng(43), noise_std=0.02)
        np.testing.assert_array_equal(a, b)
        assert not np.array_equal(a, c)


def test_human_rise_time_and_snap_shapes():
    rate, tau = 1000.0, 0.05
    a = S.stick_profile("climb", 3.0, rate, np.random.default_rng(1), amplitude=0.5, tau_s=tau, start_s=0.5)
    thr = a[:, 3]
    t10 = np.argmax(thr >= 0.1 * 0.5) / rate
    t90 = np.argmax(thr >= 0.9 * 0.5) / rate
    assert t90 - t10 == pytest.approx(tau * math.log(9.0), abs=2.0 / rate)  # first-order 10-90 %
    assert thr.max() == pytest.approx(0.5, abs=1e-6) and thr[-1] == pytest.approx(0.0, abs=1e-4)
    step = S.stick_profile("descend", 3.0, 100.0, np.random.default_rng(1), tau_s=0.0, start_s=0.5)
    assert step[49, 3] == 0.0 and step[50, 3] == -1.0  # tau 0: the stick jumps
    snaps = S.stick_profile("roll_snap", 4.0, 100.0, np.random.default_rng(1), sign=1, count=2)
    assert snaps[:, 0].max() == 1.0 and snaps[:, 0].min() == -1.0
    assert np.argmax(snaps[:, 0]) < np.argmin(snaps[:, 0])  # right first, then left
    stop = S.stick_profile("stop", 5.0, 100.0, np.random.default_rng(1))
    assert stop[:, 1].max() == 1.0 and abs(stop[-1, 1]) < 1e-3  # full forward, then centred


def test_figure_eight_in_position_mode_closes():
    rate = 50.0
    a = S.stick_profile("figure_eight", 12.0, rate, np.random.default_rng(3), period_s=8.0, start_s=0.5)
    v = M.position_mode_velocity(a)
    path = np.cumsum(v[:, :2], axis=0) / rate
    extent = np.ptp(path, axis=0)
    assert extent[0] > 5.0 and extent[1] > 2.0  # a real loop, forward and sideways
    assert np.linalg.norm(path[-1]) < 0.1 * extent[0]  # and back where it began


def test_generator_rejects_bad_input():
    rng = np.random.default_rng(0)
    with pytest.raises(ParamError, match="kind"):
        S.stick_profile("barrel_roll", 5.0, 50.0, rng)
    with pytest.raises(ParamError, match="rng"):
        S.stick_profile("hover", 5.0, 50.0, 7)
    with pytest.raises(ParamError, match="unknown: period_s"):
        S.stick_profile("yaw_spin", 5.0, 50.0, rng, period_s=3.0)
    with pytest.raises(ParamError, match="amplitude"):
        S.stick_profile("climb", 5.0, 50.0, rng, amplitude=1.5)
    with pytest.raises(ParamError, match="amplitude"):
        S.stick_profile("climb", 5.0, 50.0, rng, amplitude=0.0)
    with pytest.raises(ParamError, match="needs"):
        S.stick_profile("yaw_spin", 2.0, 50.0, rng, hold_s=5.0)
    with pytest.raises(ParamError, match="rate_hz"):
        S.stick_profile("hover", 5.0, 0.0, rng)
    with pytest.raises(ParamError, match="duration_s"):
        S.stick_profile("hover", -1.0, 50.0, rng)
    with pytest.raises(ParamError, match="sign"):
        S.stick_profile("roll_snap", 5.0, 50.0, rng, sign=2)
    with pytest.raises(ParamError, match="count"):
        S.stick_profile("pitch_snap", 5.0, 50.0, rng, count=0)
