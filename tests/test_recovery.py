"""The closed loop (pipeline/closedloop/: response.py, and the study's scenarios.py, policies.py,
outcomes.py, study.py, report.py): reallocation around a removed motor, the wrong-motor case, the
policies on the same flights, the hexfdi policy's streamed samples against the written flight,
determinism by seed, the params checks. Tiny sizes throughout."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pipeline.closedloop.outcomes import Limits, outcome, path_distance_m, tilt_rad
from pipeline.closedloop.policies import policy_names
from pipeline.closedloop.report import build_report, report_md
from pipeline.closedloop.scenarios import scenario, scenario_specs
from pipeline.closedloop.study import run_study
from pipeline.closedloop.response import ClosedLoop, FlightResponse
from pipeline.common.errors import ParamError
from pipeline.common.params import load_params
from pipeline.sim.airframes import airframe_from_params, allocation_matrix, failed_motor_allocation
from pipeline.sim.config import sim_config_from_params
from pipeline.sim.scenario import draw_spec
from pipeline.sim.simulator import RATE_COLUMNS, SP_COLUMNS, simulate_flights, simulate_responses

ROOT = Path(__file__).resolve().parents[1]
DETECTOR = ROOT / "tests/data/monitor/detector.npz"   # the default run's detector, kept for tests (its README)
PARAMS = load_params(ROOT / "params.yaml")
LIMITS = Limits(touchdown_ms=2.0, tilt_deg=60.0, box_m=10.0)


def _hover_block(nominal: bool, post_fault_s: float = 8.0) -> dict:
    """The training simulate block flying hover only, logs from arming; ``nominal``: the nominal
    vehicle (no domain draws, drift), no wind."""
    sim = copy.deepcopy(PARAMS["simulate"])
    if nominal:
        sim.pop("domain"), sim.pop("drift")
        sim["wind"] = {"mean_max_ms": 0.0, "turbulence_std_ms": 0.0, "gust_probability": 0.0}
    sim["mission"].update(weights={"hover": 1.0}, log_start_fraction=0.0, post_fault_s=post_fault_s, onset_s=[1.0, 2.0],
                          healthy_extra_s=0.0)
    return sim


def _hexa(nominal: bool, n: int, severity: float = 0.0, seed: int = 31, post_fault_s: float = 8.0):
    cfg = sim_config_from_params(_hover_block(nominal, post_fault_s))
    af = airframe_from_params("typhoon_h480", PARAMS["airframes"])
    return af, cfg, [draw_spec(seed, i, i % 6 + 1, 6, cfg, severity=severity) for i in range(n)]


def test_failed_motor_allocation_removes_the_column_and_keeps_the_rest():
    af = airframe_from_params("typhoon_h480", PARAMS["airframes"])
    full = allocation_matrix(af)
    E = af.effectiveness(af.k_moment_alloc)
    for motor in range(1, 7):
        mix = failed_motor_allocation(af, motor)
        assert np.all(mix[motor - 1] == 0.0)
        # roll, pitch, yaw and thrust still reach the vehicle, each at the full matrix's scale (PX4 keeps it)
        assert np.allclose(E @ mix, E @ full, atol=1e-9)
    with pytest.raises(ParamError, match="motor"):
        failed_motor_allocation(af, 7)


def test_reallocation_holds_hover_on_the_nominal_hexa_with_any_motor_removed():
    """Each motor stops in turn and the controller is told at once; with a landing too slow to
    matter (1 mm/s) the vehicle holds its hover: level, at its altitude, over its point."""
    af, cfg, specs = _hexa(True, 6)
    res = simulate_responses(specs, [FlightResponse("oracle")] * 6, af, cfg, ClosedLoop(descent_ms=0.001))
    for r in res:
        after = r.t_s >= r.response["told_s"] + 1.0             # the first second is the transient
        assert r.response["told_motor"] == r.spec.fault_motor
        assert r.end_reason == "post_fault_elapsed", r.spec.fault_motor
        assert np.degrees(tilt_rad(r.euler_rad[after])).max() < 10.0
        assert np.abs(r.pos_m[after, 2] - r.pos_sp_m[after, 2]).max() < 0.3
        assert np.hypot(*(r.pos_m[after, :2] - r.pos_m[after][0, :2]).T).max() < 0.5
        assert np.all(r.u[after, r.spec.fault_motor - 1] == 0.0)  # the removed motor is commanded 0


def test_none_is_the_open_loop_simulation_bit_for_bit():
    af, cfg, specs = _hexa(False, 4, post_fault_s=3.0)
    base = simulate_flights(specs, af, cfg)
    none = simulate_responses(specs, [FlightResponse("none")] * 4, af, cfg, ClosedLoop(1.0))
    for a, b in zip(base, none):
        pd.testing.assert_frame_equal(a.frame(), b.frame())
        assert np.array_equal(a.pos_m, b.pos_m) and np.array_equal(a.u, b.u) and a.end_reason == b.end_reason


def test_a_wrong_motor_is_removed_as_told_and_the_failed_one_keeps_failing():
    """Told motor 4 while motor 1 has stopped: nothing special -- the allocation drops 4 (its command
    0), motor 1 has no thrust (the fault), and up to the tell the flight is the untold one."""
    af, cfg, specs = _hexa(True, 2)
    specs = [specs[0], specs[0]]                                  # motor 1 stops
    res = simulate_responses(specs, [FlightResponse("none"), FlightResponse("oracle", 0.1, motor=4)], af, cfg,
                             ClosedLoop(1.0))
    none, wrong = res
    told = wrong.response["told_s"]
    assert wrong.response["told_motor"] == 4 and abs(told - (wrong.spec.onset_s + 0.1)) < 0.005
    k = int(np.sum(wrong.t_s < told - 1e-9))                     # the log rows before the tell
    assert k > 50 and np.array_equal(wrong.pos_m[:k], none.pos_m[:k]) and np.array_equal(wrong.u[:k], none.u[:k])
    after = wrong.t_s > told + 1e-9
    assert np.all(wrong.u[after, 3] == 0.0) and np.all(wrong.u[after, 0] >= 0.0)
    onset = wrong.t_s >= wrong.spec.onset_s + 0.3                # the rotor's lag: stopped within 0.3 s
    assert wrong.rotor_w_rad_s[onset, 0].max() < 1.0            # motor 1 stays stopped whatever the controller does
    right = simulate_responses(specs, [FlightResponse("oracle", 0.1)] * 2, af, cfg, ClosedLoop(1.0))[0]
    # two motors without thrust on the same side of the hexa: the physics gives it more tilt than the right one
    assert outcome(wrong, LIMITS)["max_tilt_deg"] > outcome(right, LIMITS)["max_tilt_deg"]


def _study_params(**over) -> dict:
    r = copy.deepcopy(PARAMS["recovery"])
    r.update(flights_per_scenario=4, healthy_flights=0, post_fault_s=8.0,
             policies={"none": True, "hexfdi": True, "oracle_delays_ms": [0, 200]},
             scenarios={"hexa_hover_stop": {"airframe": "typhoon_h480", "mission": "hover", "severity": 0.0},
                        "hexa_cruise8_stop": {"airframe": "typhoon_h480", "mission": "cruise", "speed_ms": 8.0,
                                              "severity": 0.0, "onset_s": [4.0, 5.0]}})
    r.update(over)
    return r


def _study(r: dict) -> dict:
    return run_study(r, PARAMS["simulate"], PARAMS["airframes"], PARAMS["soak"], str(DETECTOR))


def test_oracle_0_is_never_worse_than_none_and_the_study_is_deterministic_by_seed():
    r = _study_params()
    a = _study(r)
    surv = lambda s, p: np.mean([not o["crash"] for o in s["rows"] if o["policy"] == p])
    assert surv(a, "oracle_0") >= surv(a, "none")
    for sc in ("hexa_hover_stop", "hexa_cruise8_stop"):        # per scenario too
        rows = [o for o in a["rows"] if o["scenario"] == sc]
        assert sum(not o["crash"] for o in rows if o["policy"] == "oracle_0") >= \
            sum(not o["crash"] for o in rows if o["policy"] == "none")
    rows = lambda s: pd.DataFrame(s["rows"])
    small = {**r, "flights_per_scenario": 1, "post_fault_s": 3.0}  # determinism needs a short flight each
    once = rows(_study(small))
    assert len(once) == 2 * 4 and once.equals(rows(_study(small)))   # the same seed: the same flights and outcomes
    assert not rows(_study({**small, "seed": r["seed"] + 7})).equals(once)
    report = build_report(a, r, "pytest", 1.0)
    md = report_md(report)
    assert "| hexa_hover_stop | 4 |" in md and "## The goal" in md
    assert report["headline"]["survival_oracle_0"] == report["survival"]["all_typhoon_h480_stop"]["oracle_0"]["survival"]


def test_hexfdi_streams_the_flight_table_rows_and_its_alarm_is_the_written_flights():
    """The runtime in the loop gets the rows the flight table holds (noise, vibration, topic hold
    and latency of the training domain), and scoring the written flight afterwards gives the alarm
    that told the controller, at the same step."""
    from hexfdi_runtime import Detector
    from pipeline.sim.dataset import write_dataset

    sim = _hover_block(False)
    sim["domain"]["log_noise_rad_s"] = [0.1, 0.6]                  # every flight noisy, with vibration
    cfg = sim_config_from_params(sim)
    af = airframe_from_params("typhoon_h480", PARAMS["airframes"])
    specs = [draw_spec(41, i, i % 6 + 1, 6, cfg, severity=0.0) for i in range(6)] + \
        [draw_spec(41, 6, 0, 6, cfg)]                                # and a healthy flight
    assert sum(bool(s.domain.topic_rate_hz < 50) for s in specs) >= 2
    res = simulate_responses(specs, [FlightResponse("hexfdi")] * len(specs), af, cfg,
                             ClosedLoop(1.0, detector=str(DETECTOR)), keep_samples=True)
    det = Detector.load(DETECTOR)
    cols = list(RATE_COLUMNS + SP_COLUMNS)
    for r in res:
        table = r.frame()[cols].to_numpy(np.float32)
        assert np.array_equal(r.response["streamed"], table, equal_nan=True)
        import tempfile
        with tempfile.TemporaryDirectory() as d:                     # the flight as written to disk
            write_dataset([r], d)
            written = pd.read_csv(Path(d) / f"{r.spec.flight_id}.csv")[cols].to_numpy(np.float32)
        assert np.array_equal(written, table, equal_nan=True)
        finite = int(np.argmin(np.isfinite(written).all(axis=1))) if not np.isfinite(written).all() else len(written)
        verdicts = det.scan(written[:finite].astype(np.float64))   # a tumbling flight that overflowed: up to there
        first = next((v for v in verdicts if v.alarm), None)
        if r.response["told_motor"]:
            assert first is not None and first.alarm_step == r.response["alarm_step"]
            assert first.alarm_motor == r.response["told_motor"]
            assert abs(r.response["told_s"] - r.t_s[first.alarm_step]) < 1e-9
        else:
            assert first is None
    assert sum(r.response["told_motor"] == r.spec.fault_motor for r in res[:6]) >= 4


def test_outcome_crash_rules():
    from types import SimpleNamespace

    from pipeline.sim.scenario import FlightSpec

    spec = FlightSpec("f", 1, 0, "hover", 1, 1.0, 0.0, 3.0, 0.0, 5.0, 0.5)
    t = np.arange(0, 3.0, 0.02)
    n = len(t)
    base = dict(spec=spec, t_s=t, pos_m=np.zeros((n, 3)) + [0, 0, -3.0], pos_sp_m=np.zeros((n, 3)) + [0, 0, -3.0],
                euler_rad=np.zeros((n, 3)), rates_rad_s=np.zeros((n, 3), np.float32), end_reason="post_fault_elapsed",
                end_s=t[-1], response={"told_motor": 1, "told_s": 1.0, "impact_vz_ms": np.nan})
    ok = outcome(SimpleNamespace(**base), LIMITS)
    assert not ok["crash"] and ok["right_motor"] and ok["told_delay_ms"] == 0.0
    hard = outcome(SimpleNamespace(**{**base, "end_reason": "impact",
                                      "response": {**base["response"], "impact_vz_ms": 3.5}}), LIMITS)
    assert hard["crash"] and hard["crash_reason"] == "impact" and hard["touchdown_ms"] == 3.5
    e = np.zeros((n, 3))
    e[100, 0] = np.radians(70.0)
    tilted = outcome(SimpleNamespace(**{**base, "euler_rad": e}), LIMITS)
    assert tilted["crash_reason"] == "tilt" and tilted["onset_tilt_deg"] == 0.0
    assert tilted["tilt_limit_ms"] == pytest.approx(1000 * (t[100] - spec.onset_s))   # when it passed the limit
    assert np.isnan(ok["tilt_limit_ms"])
    e[100, 0] = np.radians(70.0)
    e[:40, 0] = 0.0
    p = base["pos_m"].copy()
    p[120, 0] = 12.0
    assert outcome(SimpleNamespace(**{**base, "pos_m": p}), LIMITS)["crash_reason"] == "box"


def test_the_box_is_around_the_missions_path_not_its_moving_setpoint():
    """A vehicle at its tilt limit falls behind a cruise setpoint that runs ahead: on the line it is
    on the mission; 12 m to the side of the line it has left the box. Once told, the landing's
    path is the reference."""
    from types import SimpleNamespace

    from pipeline.sim.scenario import FlightSpec

    spec = FlightSpec("f", 1, 0, "survey", 1, 1.0, 0.0, 3.0, 0.0, 5.0, 0.5)
    t = np.arange(0, 6.0, 0.02)
    n = len(t)
    sp = np.zeros((n, 3)) + [0, 0, -10.0]
    sp[:, 0] = 12.0 * t                        # the setpoint at 12 m/s along x
    pos = sp.copy()
    pos[:, 0] = 7.0 * t                        # the vehicle makes 7 m/s: 15 m behind after 3 s
    base = dict(spec=spec, t_s=t, pos_m=pos, pos_sp_m=sp, euler_rad=np.zeros((n, 3)),
                rates_rad_s=np.zeros((n, 3), np.float32), end_reason="post_fault_elapsed", end_s=t[-1],
                response={"told_motor": 0, "told_s": np.inf, "impact_vz_ms": np.nan})
    lagging = outcome(SimpleNamespace(**base), LIMITS)
    assert not lagging["crash"] and lagging["drift_m"] < 0.2
    assert np.hypot(*(pos - sp)[-1, :2]) > 2 * LIMITS.box_m          # the moving setpoint's distance would say box
    off = pos.copy()
    off[t > 4.0, 1] = 12.0                     # 12 m to the side of the line
    side = outcome(SimpleNamespace(**{**base, "pos_m": off}), LIMITS)
    assert side["crash"] and side["crash_reason"] == "box" and abs(side["drift_m"] - 12.0) < 0.01
    # told at 2 s: from then on the landing path is the reference (here a hover where it was told)
    landing = t >= 2.0
    sp2 = sp.copy()
    sp2[landing, :2] = pos[np.argmax(landing), :2]
    d = path_distance_m(pos, sp2, landing)
    assert np.allclose(d[landing], np.abs(pos[landing, 0] - pos[np.argmax(landing), 0]))
    told = {**base, "pos_sp_m": sp2, "response": {"told_motor": 1, "told_s": 2.0, "impact_vz_ms": np.nan}}
    assert outcome(SimpleNamespace(**told), LIMITS)["crash_reason"] == "box"   # it flew on 28 m past the point


def test_params_are_checked_with_their_names():
    assert policy_names({"none": True, "hexfdi": False, "oracle_delays_ms": [100, 0]}) == ["none", "oracle_0",
                                                                                           "oracle_100"]
    both = {"none": True, "hexfdi": False, "oracle_delays_ms": [0, 200], "full_oracle_delays_ms": [0, 150, 200]}
    assert policy_names(both) == ["none", "oracle_0", "oracle_200"]
    assert policy_names(both, full=True) == ["none", "oracle_0", "oracle_150", "oracle_200"]
    with pytest.raises(ParamError, match="recovery.policies.full_oracle_delays_ms"):
        policy_names({**both, "full_oracle_delays_ms": "soon"}, full=True)
    with pytest.raises(ParamError, match="recovery.policies.oracle_delays_ms"):
        policy_names({"none": True, "hexfdi": True, "oracle_delays_ms": [-1]})
    with pytest.raises(ParamError, match="recovery.policies"):
        policy_names({"none": True, "hexfdi": True})
    r = PARAMS["recovery"]
    with pytest.raises(ParamError, match="recovery.scenarios.x"):
        scenario("x", {"airframe": "typhoon_h480", "mission": "hover", "severity": 0.0, "speed": 3}, PARAMS["simulate"], r)
    with pytest.raises(ParamError, match="recovery.scenarios.x.mission"):
        scenario("x", {"airframe": "typhoon_h480", "mission": "loiter", "severity": 0.0}, PARAMS["simulate"], r)
    with pytest.raises(ParamError, match="severity"):
        scenario("x", {"airframe": "typhoon_h480", "mission": "hover"}, PARAMS["simulate"], r)
    with pytest.raises(ParamError, match="recovery.limits.tilt_deg"):
        Limits.from_params({"touchdown_ms": 2.0, "tilt_deg": 0, "box_m": 10.0})
    with pytest.raises(ParamError, match="recovery.descent_ms"):
        ClosedLoop(0.0)
    with pytest.raises(ParamError, match="recovery.descent_ms"):   # a missing key: never a default of its own
        _study({k: v for k, v in _study_params().items() if k != "descent_ms"})
    with pytest.raises(ParamError, match="recovery.full"):
        _study(_study_params(full="yes"))
    sc = scenario("p", {"airframe": "quad_x", "mission": "cruise", "speed_ms": 6.0, "partial": [0.5, 0.8]},
                  PARAMS["simulate"], r)
    af, cfg, specs = scenario_specs(sc, PARAMS["airframes"], 5, 0, 4)
    assert [s.fault_motor for s in specs] == [1, 2, 3, 4] and all(0.5 <= s.severity <= 0.8 for s in specs)
    assert cfg.mission.survey_speed_ms == (6.0, 6.0) or list(cfg.mission.survey_speed_ms) == [6.0, 6.0]


def test_the_stage_writes_its_reports(tmp_path, monkeypatch):
    """pipeline.stages.recovery on a tiny recovery block: the four outputs, the headline's numbers."""
    import json
    import shutil

    import yaml

    from pipeline.stages import recovery as stage

    params = copy.deepcopy(PARAMS)
    params["recovery"] = _study_params(flights_per_scenario=2, healthy_flights=1, healthy_flight_s=[4.0, 5.0],
                                       post_fault_s=5.0, batches=1,
                                       scenarios={"hexa_hover_stop": {"airframe": "typhoon_h480", "mission": "hover",
                                                                      "severity": 0.0}})
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    (tmp_path / "models").mkdir()
    (tmp_path / "reports").mkdir()
    shutil.copy(DETECTOR, tmp_path / "models/detector.npz")
    monkeypatch.delenv("DVC_ROOT", raising=False)
    monkeypatch.chdir(tmp_path)
    assert stage.main([]) == 0
    for path in stage.OUTS:
        assert (tmp_path / path).stat().st_size > 0, path
    report = json.loads((tmp_path / "reports/recovery.json").read_text())
    assert report["faulty_flights"] == 2 and report["healthy"]["flights"] == 1
    assert set(report["headline"]) == {"survival_hexfdi", "survival_none", "survival_oracle_0", "healthy_reallocated"}
    params["recovery"]["seed"] = params["soak"]["seed"]
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    with pytest.raises(ParamError, match="recovery.seed"):
        stage.main([])
