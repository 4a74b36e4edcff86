"""The simulator's batching and per-flight fast paths against straightforward references: a batch
that drops its ended flights and runs longest flight first, the balanced split into batches, the
block-wise stacking of the tracks, and the rewritten pieces of the manual pilot (stick lag, height
clamp, tilt cosine, Acro levelling, the pilot's thrust). Each rewrite only changes how many numpy
calls compute the same floating-point operations, so everything here is compared exactly (bit
for bit), as the soak's data must stay the same file for the same params."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import yaml

from pipeline.sim import manual_modes as M
from pipeline.sim import pilot
from pipeline.sim import quaternion as Q
from pipeline.sim import sticks as S
from pipeline.sim.airframes import airframe_from_params
from pipeline.sim.config import sim_config_from_params
from pipeline.sim.dataset import STEP_COST_FLIGHTS, balanced_batch_sizes, simulate_dataset
from pipeline.sim.scenario import draw_spec
from pipeline.sim.simulator import _stack_rows, simulate_flights

with open("params.yaml") as f:
    PARAMS = yaml.safe_load(f)
AF = airframe_from_params("typhoon_h480", PARAMS["airframes"])
FIELDS = ("t_s", "rates_rad_s", "rates_sp_rad_s", "label", "pos_m", "vel_ms", "euler_rad", "rotor_w_rad_s", "u",
          "pos_sp_m", "on_ground")


def _assert_same_flight(a, b):
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert repr(a.manifest_row()) == repr(b.manifest_row())                  # NaN never equals itself


# -- references ---------------------------------------------------------------------------------
def ref_hand_lag(target, alpha):
    """The lag as it was: one clipped numpy row update per sample."""
    out = np.empty_like(target)
    y = np.zeros(target.shape[1:])
    for k in range(target.shape[0]):
        y = np.clip(y + alpha * (target[k] - y), -1.0, 1.0)
        out[k] = y
    return out


def ref_clamped_integral(start, step, lo, hi):
    z, zc = [], float(start)
    for v in step:
        z.append(zc)
        zc = min(max(zc + v, lo), hi)
    return np.array(z, dtype=float)


def ref_hold_thrust(thrust, q_sp_pos, q, thr_min, thr_max):
    cos_pos = np.maximum(Q.dcm_z(q_sp_pos)[:, 2], 1e-3)
    cos_now = np.maximum(Q.dcm_z(q)[:, 2], 0.5)
    return np.clip(thrust * cos_pos / cos_now, thr_min, thr_max)


def _random_q(rng, n):
    q = Q.normalize(rng.normal(size=(n, 4)))
    q[: n // 8] = [1.0, 0.0, 0.0, 0.0]                       # level, exactly
    q[n // 8: n // 4, 1:3] = 0.0                             # yaw only
    return q


# -- the manual pilot's pieces ------------------------------------------------------------------
@pytest.mark.parametrize("noise", [0.0, 0.3])
def test_hand_lag_matches_row_loop(noise):
    rng = np.random.default_rng(3)
    target = np.zeros((400, 4))                              # column 1 stays centred (the skipped loop)
    target[50:200, 0] = 1.2                                  # into the end stop
    target[120:300, 2] = -0.5
    target[300:, 3] = -0.0
    if noise:
        target[:, [0, 2, 3]] += rng.normal(0.0, noise, (400, 3))
    for alpha in (0.33, 1.0):
        np.testing.assert_array_equal(S._hand_lag(target, alpha), ref_hand_lag(target, alpha))
    sticks = S.stick_profile("figure_eight", 9.0, 50.0, np.random.default_rng(7), noise_std=noise)
    assert np.all(np.abs(sticks) <= 1.0) and np.all(sticks[:, 2:] == 0.0) == (noise == 0.0)


def test_clamped_integral_matches_scalar_loop():
    rng = np.random.default_rng(1)
    clamped = 0
    for trial in range(400):
        T = int(rng.integers(0, 2500))
        kind = trial % 4
        if kind == 0:
            step = rng.normal(0, 0.01, T)
        elif kind == 1:                                      # held climbs and descents: runs at the limits
            step = np.repeat(rng.normal(0, 0.02, T // 50 + 1), 50)[:T]
        elif kind == 2:
            step = np.where(rng.random(T) < 0.3, 0.0, rng.normal(0, 0.05, T))
        else:                                                # zero and tiny steps at a limit
            step = np.repeat(rng.choice([-0.01, 0.0, 0.01, 1e-20, -1e-20], T // 20 + 1), 20)[:T]
        lo = -float(rng.uniform(0.1, 2.0))
        hi = lo + float(rng.uniform(0.0, 2.0))
        start = float(rng.uniform(lo - 0.5, hi + 0.5))        # may start outside: z_0 is kept as given
        z = pilot.clamped_integral(start, step, lo, hi, chunk=int(rng.choice([7, 64, 4096])))
        ref = ref_clamped_integral(start, step, lo, hi)
        np.testing.assert_array_equal(z, ref)
        clamped += bool(np.any(ref[1:] == lo) or np.any(ref[1:] == hi))
    assert clamped > 100                                     # the limits were hit


def test_position_tracks_height_matches_scalar_loop():
    rng = np.random.default_rng(5)
    sticks = np.zeros((20000, 4))
    sticks[:, 3] = np.repeat(rng.choice([-1.0, -0.5, 0.0, 0.7, 1.0], 40), 500)   # climbs into both limits
    yaw = np.zeros(len(sticks))
    pos, vel = pilot.position_tracks(sticks, 0.004, np.array([0.0, 0.0, -3.0]), yaw, 0.5, 3.0, M.DEFAULT_PARAMS)
    v = M.position_mode_velocity(sticks, M.DEFAULT_PARAMS, yaw_rad=yaw)
    vz = M.alpha_filter(v[:, 2], 0.004, 0.2)
    z = ref_clamped_integral(-3.0, (vz * 0.004).tolist(), -(3.0 + pilot.MAX_CLIMB_M), -pilot.MIN_ALTITUDE_M)
    np.testing.assert_array_equal(pos[:, 2], z)
    assert z.min() == -(3.0 + pilot.MAX_CLIMB_M) and z.max() == -pilot.MIN_ALTITUDE_M


def test_tilt_cosine_and_roll_pitch_match_the_full_helpers():
    rng = np.random.default_rng(2)
    q = _random_q(rng, 256)
    np.testing.assert_array_equal(Q.cos_tilt(q), Q.dcm_z(q)[:, 2])
    np.testing.assert_array_equal(Q.roll_pitch(q), Q.to_euler(q)[:, :2])
    for n in (1, 2, 7):
        np.testing.assert_array_equal(Q.roll_pitch(q[:n]), Q.to_euler(q[:n])[:, :2])


def test_hold_thrust_and_acro_rates_match_references():
    rng = np.random.default_rng(4)
    B = 200
    q, q_sp = _random_q(rng, B), _random_q(rng, B)
    thrust = rng.uniform(0.0, 1.2, B)
    np.testing.assert_array_equal(pilot.attitude_hold_thrust(thrust, q_sp, q, 0.12, 1.0),
                                  ref_hold_thrust(thrust, q_sp, q, 0.12, 1.0))
    sticks = rng.uniform(-1, 1, (B, 3))
    euler = Q.to_euler(q)
    p = M.DEFAULT_PARAMS
    np.testing.assert_array_equal(pilot.acro_rates(sticks, euler[:, :2], 3.0, p, p.acro_rate_max_rad_s),
                                  pilot.acro_rates(sticks, euler, 3.0, p))


# -- stacking, the split, the shrinking batch ---------------------------------------------------
def test_block_stacking_matches_padded_stack():
    rng = np.random.default_rng(6)
    arrays = [rng.normal(size=(int(n), 3)) for n in rng.integers(1, 900, 9)]
    n_ctrl = max(len(a) for a in arrays) + 37
    padded = np.stack([np.concatenate([a, np.repeat(a[-1:], n_ctrl - len(a), axis=0)]) for a in arrays], axis=1)
    for k0, k1, n in [(0, 512, 9), (512, 1024, 9), (300, 301, 4), (n_ctrl - 5, n_ctrl + 20, 2)]:
        block = _stack_rows(arrays, k0, k1, n)
        want = padded[k0:min(k1, n_ctrl), :n]
        np.testing.assert_array_equal(block[:len(want)], want)
        np.testing.assert_array_equal(block[len(want):], np.broadcast_to(padded[-1, :n], block[len(want):].shape))
    flat = [a[:, 0] for a in arrays] + [np.ones(1)]            # (T_b,) series and a constant one
    np.testing.assert_array_equal(_stack_rows(flat, 10, 20, 10)[:, -1], 1.0)


def test_balanced_batch_sizes():
    rng = np.random.default_rng(8)
    for n, k in [(150, 2), (57, 3), (5, 2), (3, 2), (1, 2), (40, 1), (9, 4)]:
        ends = np.sort(rng.uniform(10.0, 300.0, n))
        sizes = balanced_batch_sizes(list(ends), k)
        assert sum(sizes) == n and len(sizes) == max(1, min(k, n // 2))
        assert all(s >= 2 for s in sizes) or n < 2
        if len(sizes) == 2:                                   # the best cut of all two-batch splits
            cost = lambda a, b: STEP_COST_FLIGHTS * ends[b - 1] + ends[a:b].sum()
            best = min(max(cost(0, m), cost(m, n)) for m in range(2, n - 1))
            assert max(cost(0, sizes[0]), cost(sizes[0], n)) == pytest.approx(best, rel=1e-12)


def _short_block(mission_weights: dict) -> dict:
    sim = copy.deepcopy(PARAMS["simulate"])
    sim["mission"].update({"weights": mission_weights, "onset_s": [2.0, 9.0], "post_fault_s": 1.0,
                           "healthy_extra_s": 0.0})
    return sim


def test_a_flight_is_the_same_in_any_batch_of_two_or_more():
    """Flights of different lengths (the batch drops each at its end, down to two rows) with the
    default domain randomisation, drift, latencies and faults: each flight's every logged array is
    the same as in a batch of two (where nothing is ever dropped). The pairs are neighbours in
    length, the last flight paired with the first."""
    sim = _short_block({"manual_acro": 1.0, "manual_stabilized": 1.0, "waypoints": 1.0, "hover": 1.0})
    cfg = sim_config_from_params(sim)
    specs = [draw_spec(41, i, i % 3, AF.n_motors, cfg) for i in range(7)]
    assert len({round(s.end_s, 6) for s in specs}) == 7                  # lengths differ: flights are dropped
    together = dict(zip((s.flight_id for s in specs), simulate_flights(specs, AF, cfg, progress=False)))
    by_length = sorted(specs, key=lambda s: s.end_s)
    pairs = [by_length[i:i + 2] for i in range(0, 6, 2)] + [[by_length[6], by_length[0]]]
    for pair in pairs:
        for s, r in zip(pair, simulate_flights(pair, AF, cfg, progress=False)):
            _assert_same_flight(together[s.flight_id], r)


def test_the_split_into_batches_does_not_change_a_flight():
    sim = _short_block({"manual_position": 1.0, "yaw_turns": 1.0, "survey": 1.0})
    runs = [simulate_dataset(sim, PARAMS["airframes"], flights=9, seed=13, fault_motor=0, progress=False,
                             batches=n) for n in (1, 2, 3)]
    assert len({round(r.spec.end_s, 6) for r in runs[0]}) == 9
    for other in runs[1:]:
        for a, b in zip(runs[0], other):
            _assert_same_flight(a, b)


def test_dropping_flights_keeps_the_first_rows_of_every_per_flight_array():
    """_BatchState.keep_first on a batch with domain draws, drift, latencies, manual pilots and
    faults: every array it holds (directly, in its log dict, or inside the body, controller state,
    physics, controller, drift and manual pilots) that had the batch's B flights along its flight
    axis keeps exactly its first n rows."""
    import dataclasses

    from pipeline.sim.simulator import _start_batch

    sim = _short_block({"manual_acro": 1.0, "manual_stabilized": 1.0, "waypoints": 1.0})
    cfg = sim_config_from_params(sim)
    specs = sorted([draw_spec(41, i, i % 3, AF.n_motors, cfg) for i in range(7)], key=lambda s: -s.end_s)
    B, n = len(specs), 3
    state = _start_batch(specs, AF, cfg, None).state
    assert state.drift is not None and state.manual is not None

    def arrays(state) -> dict:
        """path -> (array, flight axis) of every array the state holds, and one level inside its objects."""
        out = {}
        for f in dataclasses.fields(state):
            value, axis = getattr(state, f.name), f.metadata.get("flight_axis", 0)
            if isinstance(value, np.ndarray):
                out[f.name] = value, axis
            elif isinstance(value, dict):
                out.update({f"{f.name}[{k}]": (v, axis) for k, v in value.items()})
            elif value is not None:
                out.update({f"{f.name}.{k}": (v, 0) for k, v in vars(value).items() if isinstance(v, np.ndarray)})
        return out

    before = {p: (a, ax) for p, (a, ax) in arrays(state).items() if a.ndim > ax and a.shape[ax] == B}
    assert len(before) > 30
    state.keep_first(n)
    after = arrays(state)
    for path, (a, ax) in before.items():
        kept, want = after[path][0], a[(slice(None),) * ax + (slice(n),)]
        assert kept.shape == want.shape and np.array_equal(kept, want), path
    assert state.n == n
