"""The soak's pieces: the Poisson bound against known values, alarm events in a long flight,
a baseline's verdicts under the rule, the soak's flight settings and its table."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from pipeline.common.errors import ParamError
from pipeline.soak.flights import soak_simulate_params
from pipeline.soak.scoring import alarm_events, flight_phase, poisson_upper, score_windows, summarize, table_md, totals


def test_poisson_upper_bound_known_values():
    # one-sided 95 %: 0 events -> -ln(0.05) = 2.9957; 1 -> 4.7439; 5 -> 10.5130 (Garwood's table);
    # 90 %: 0 -> -ln(0.1) = 2.3026
    assert poisson_upper(0) == pytest.approx(-math.log(0.05), rel=1e-9)
    assert poisson_upper(1) == pytest.approx(4.7439, abs=1e-4)
    assert poisson_upper(5) == pytest.approx(10.5130, abs=1e-4)
    assert poisson_upper(0, 0.90) == pytest.approx(math.log(10), rel=1e-9)
    # its definition: P(X <= k | mean = bound) = 1 - confidence
    from scipy.stats import poisson

    for k in (0, 3, 12):
        assert poisson.cdf(k, poisson_upper(k)) == pytest.approx(0.05, abs=1e-9)
    for bad in (-1, 1.5):
        with pytest.raises(ValueError):
            poisson_upper(bad)
    with pytest.raises(ValueError):
        poisson_upper(0, 1.0)


def test_alarm_events_count_every_run_that_reaches_k():
    cls = np.array([0, 2, 2, 2, 2, 0, 3, 3, 3, 0, 2, 2, 2, 2, 2, 2, 0])
    prob = np.ones(len(cls))
    ev, longest = alarm_events(cls, prob, k=3, min_probability=0.0)
    assert ev.tolist() == [3, 8, 12] and longest == 6      # a latched alarm would count one
    prob[7] = 0.5                                             # below the floor: motor 3's run breaks
    ev, _ = alarm_events(cls, prob, k=3, min_probability=0.7)
    assert ev.tolist() == [3, 12]
    assert alarm_events(np.zeros(0, int), np.zeros(0), 3, 0.0)[1] == 0


def test_baseline_verdicts_under_the_rule_per_flight():
    # two flights, windows shuffled: runs never continue across flights
    pred = np.array([1, 1, 1, 0, 1, 1, 1, 1])
    flight = np.array(["a", "a", "a", "a", "b", "b", "b", "b"])
    step = np.array([3, 4, 5, 6, 3, 4, 5, 6])
    t = step * 0.02 + 10.0
    perm = np.array([7, 0, 5, 2, 1, 6, 3, 4])
    meta = pd.DataFrame({"flight_id": ["a", "b"], "mission": ["hover", "waypoints"], "liftoff_s": [0.0, np.nan],
                         "altitude_m": [2.0, 2.0]})
    r = score_windows(pred[perm], flight[perm], step[perm], t[perm], meta, "simulated",
                      {"takeoff_speed_ms": 1.0, "hover_settle_s": 1.0}, k=3, confidence=0.95)
    assert r["false_alarms"] == 2 and r["longest_run"] == 4 and r["margin_to_k"] == -1 and r["flights"] == 2
    assert [(e["flight_id"], e["t_s"], e["mission"], e["phase"]) for e in r["events"]] == \
        [("a", 10.1, "hover", "mission"), ("b", 10.1, "waypoints", "airborne")]
    assert r["hours"] == pytest.approx(8 / 50 / 3600) and r["events_listed"] == 2
    many = summarize([{"t_s": i} for i in range(120)], 1.0, 9, 3, 6, 0.95)
    assert many["false_alarms"] == 120 and len(many["events"]) == many["events_listed"] == 50
    assert r["false_alarms_per_hour_upper"] == pytest.approx(poisson_upper(2) / r["hours"])


def test_flight_phase():
    m = {"liftoff_s": 1.0, "altitude_m": 3.0}
    mission = {"takeoff_speed_ms": 1.5, "hover_settle_s": 1.0}
    assert flight_phase(2.0, m, mission) == "take-off"        # climb ends at 3 s, settling at 4 s
    assert flight_phase(4.5, m, mission) == "mission"
    assert flight_phase(0.5, {"liftoff_s": float("nan")}, mission) == "airborne"


def test_soak_flight_settings():
    sim = {"seed": 1, "batch_size": 128, "mission": {"onset_s": [2.0, 5.0], "post_fault_s": 3.0,
                                                   "max_duration_s": 120.0, "weights": {"hover": 1.0},
                                                   "altitude_m": [2.5, 5.0], "takeoff_speed_ms": 1.5,
                                                   "hover_settle_s": 1.0, "arm_idle_s": 0.5}}
    out, n = soak_simulate_params(sim, {"hours": 1.0, "flight_s": [100.0, 200.0],
                                        "mission_weights": {"waypoints": 1.0}})
    assert n == 24 and out["mission"]["onset_s"] == [97.0, 197.0]          # + post_fault_s 3 = 100 .. 200 s
    assert out["mission"]["max_duration_s"] > 200.0 + 3.0 and out["mission"]["weights"] == {"waypoints": 1.0}
    assert out["batch_size"] == 128 and sim["mission"]["onset_s"] == [2.0, 5.0]   # the input is not changed
    for bad, key in (({"hours": 0, "flight_s": [1, 2]}, "soak.hours"),
                     ({"hours": 1, "flight_s": [5, 2]}, "soak.flight_s"),
                     ({"hours": 1, "flight_s": 10}, "soak.flight_s")):
        with pytest.raises(ParamError, match=key.replace(".", r"\.")):
            soak_simulate_params(sim, bad)


def test_totals_and_table():
    ev = [{"condition": "real_logs", "flight_id": "x", "t_s": 0.64, "motor": 5, "mission": "unknown",
           "phase": "airborne"}]
    conds = {"simulated": summarize([], 2.0, 5, 35, 6, 0.95), "real_logs": summarize(ev, 0.01, 7, 1, 6, 0.95)}
    all_ = totals(conds, 0.95)
    assert all_["false_alarms"] == 1 and all_["hours"] == pytest.approx(2.01) and all_["longest_run"] == 7
    report = {"alarm": {"k": 6}, "confidence": 0.95,
              "conditions": {c: {"flights": v["flights"], "hours": v["hours"]} for c, v in conds.items()},
              "models": {"lstm_rf": {"conditions": conds, "all": all_}, "svm": {"error": "ValueError: boom"}}}
    md = table_md(report)
    assert "| lstm_rf | 0 in 2.00 h (<= 1.50/h), run 5 |" in md
    assert "| real_logs | x | 0.64 | 5 | unknown | - | airborne |" in md and "failed: ValueError: boom" in md


class _FakeScan:
    def __init__(self, cls, prob, n):
        self.cls, self.probability, self.n_samples = cls, prob, n


class _FakeDetector:
    """Window j's class and probability are read off sample P + j's roll rate and pitch rate."""
    P, startup_steps = 3, 0

    def __init__(self, alarm):
        self.alarm = alarm

    def scan_arrays(self, signals, exact_probability=False):
        return _FakeScan(signals[self.P:, 0].astype(int), signals[self.P:, 1], len(signals))


def _flight(fid, cls, prob, label=None):
    n = len(cls)
    from pipeline.sources.table import SIGNALS

    df = pd.DataFrame({"flight_id": fid, "t": np.arange(n) * 0.02})
    for c in SIGNALS:
        df[c] = 0.0
    df["roll_rate"], df["pitch_rate"] = np.asarray(cls, float), np.asarray(prob, float)
    df["label"] = 0 if label is None else label
    return df


def test_rule_tradeoff_counts_alarms_right_motors_and_delays():
    from pipeline.soak.scoring import rule_tradeoff

    cls = np.zeros(60, int)
    cls[20:26] = 2                                         # 6 windows naming motor 2 at probability 0.72
    healthy = _flight("h", cls, np.where(cls > 0, 0.72, 0.5))
    fcls = np.zeros(60, int)
    fcls[30:40] = 3                                        # motor 3 from row 30, onset at row 25
    faulty = _flight("f", fcls, np.where(fcls > 0, 0.9, 0.5), label=np.where(np.arange(60) >= 25, 3, 0))
    rows = rule_tradeoff(_FakeDetector, [(6, 0.7), (6, 0.75), (7, 0.7)], {"sim": (healthy, None)},
                         {"set": faulty})
    by = {(r["k"], r["min_probability"]): r for r in rows}
    assert by[(6, 0.7)]["healthy_false_alarms"] == 1
    assert by[(6, 0.75)]["healthy_false_alarms"] == 0 and by[(7, 0.7)]["healthy_false_alarms"] == 0
    # the alarm latches at row 30 + k - 1: delay (30 + k - 1 - 25) rows of 20 ms
    assert by[(6, 0.7)]["right_motor_flights"] == 1 and by[(6, 0.7)]["median_delay_ms"] == pytest.approx(200.0)
    assert by[(7, 0.7)]["median_delay_ms"] == pytest.approx(220.0)
    assert all(r["faulty_flights"] == 1 and r["false_alarms_test_sets"] == 0 for r in rows)
    assert by[(6, 0.7)]["healthy_hours"] == pytest.approx(60 / 50 / 3600)


def test_rule_tradeoff_reuses_the_healthy_scans_it_is_given_for_a_floor():
    from pipeline.soak.scoring import rule_tradeoff
    from pipeline.sources.table import SIGNALS

    cls = np.zeros(60, int)
    cls[20:26] = 2
    healthy = _flight("h", cls, np.where(cls > 0, 0.72, 0.5))
    faulty = _flight("f", np.zeros(60, int), np.full(60, 0.5), label=np.where(np.arange(60) >= 25, 3, 0))
    det = _FakeDetector({})
    given = [det.scan_arrays(healthy[SIGNALS].to_numpy(float))]
    fresh = rule_tradeoff(_FakeDetector, [(6, 0.7), (6, 0.75)], {"sim": (healthy, None)}, {"set": faulty})
    reused = rule_tradeoff(_FakeDetector, [(6, 0.7), (6, 0.75)], {"sim": (healthy, None)}, {"set": faulty},
                           healthy_scans={0.7: given})
    assert reused == fresh
    # the scans given for 0.7 are what that floor counts: an empty list means no healthy hours there
    none = rule_tradeoff(_FakeDetector, [(6, 0.7)], {"sim": (healthy, None)}, {"set": faulty},
                         healthy_scans={0.7: []})
    assert none[0]["healthy_false_alarms"] == 0 and none[0]["healthy_hours"] == 0


def test_scan_flights_in_forked_processes_is_the_scan_in_this_one(monkeypatch):
    """The soak scans its hours of flight in worker processes: the same scans, in the same order."""
    import pipeline.soak.scoring as soak
    from hexfdi_runtime import Detector

    det = Detector.load("tests/data/monitor/detector.npz")
    rng = np.random.default_rng(7)
    flights = [np.cumsum(rng.normal(0, 0.02, (n, 6)), axis=0) for n in (300, 40, 520)]
    monkeypatch.setattr(soak, "MIN_FORKED_SAMPLES", 0)
    here = soak.scan_flights(det, flights, workers=1)
    forked = soak.scan_flights(det, flights, workers=2)
    assert len(forked) == 3
    for a, b in zip(here, forked):
        assert a.n_samples == b.n_samples and a.alarm_step == b.alarm_step and a.alarm_motor == b.alarm_motor
        for field in ("cls", "probability", "run"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    assert soak._SCAN_JOB is None


def test_the_summed_probability_rule_of_the_soak_tool():
    """tools/soak_summed_rule.py: a run naming one motor latches once its summed probability reaches
    the total (once per run); a window below p_min or naming another motor ends the run."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "tools" / "soak_summed_rule.py"
    spec = importlib.util.spec_from_file_location("soak_summed_rule", path)
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    cls = np.array([0, 3, 3, 3, 3, 3, 0, 2, 2, 5, 5, 5])
    prob = np.array([.9, .6, .7, .9, .9, .9, .9, .95, .95, .6, .4, .99])
    # run of motor 3 from window 1: 0.6, 1.3, 2.2 -> latches at window 3, not again in that run
    np.testing.assert_array_equal(tool.summed_rule_events(cls, prob, 0.5, 2.0), [3])
    # motor 2's run (1.9) falls short; motor 5's is cut by the 0.4 window
    np.testing.assert_array_equal(tool.summed_rule_events(cls, prob, 0.5, 1.9), [3, 8])
    # the start-up hold: motor 3's run starts at window 3 (0.9, 1.8, 2.7) or 4 (0.9, 1.8: short)
    np.testing.assert_array_equal(tool.summed_rule_events(cls, prob, 0.5, 2.0, first_window=3), [5])
    assert len(tool.summed_rule_events(cls, prob, 0.5, 2.0, first_window=4)) == 0
    assert len(tool.summed_rule_events(cls, prob, 0.95, 1.0)) == 1 and len(tool.summed_rule_events([], [], 0.5, 1.0)) == 0


class _Always:
    """A baseline that names one motor in every window."""

    def __init__(self, motor):
        self.motor = motor

    def predict(self, X):
        return np.full(len(X), self.motor)


class _Broken:
    def predict(self, X):
        raise ValueError("boom")


def _healthy_flights(ids, n=400, seed=3, n_motors=6):
    """Healthy flights: a slow random walk of the six signals (rad/s) at 50 Hz, and their metadata."""
    from pipeline.sources.table import SIGNALS

    rng = np.random.default_rng(seed)
    parts = []
    for fid in ids:
        df = pd.DataFrame(np.cumsum(rng.normal(0, 0.01, (n, len(SIGNALS))), axis=0), columns=SIGNALS)
        df.insert(0, "t", np.arange(n) * 0.02)
        df.insert(0, "flight_id", fid)
        df["label"] = 0
        parts.append(df)
    meta = pd.DataFrame({"flight_id": list(ids), "fault_motor": 0, "n_motors": n_motors, "mission": "hover",
                         "liftoff_s": 0.0, "altitude_m": 2.0})
    return pd.concat(parts, ignore_index=True), meta


MISSION = {"takeoff_speed_ms": 1.0, "hover_settle_s": 1.0}


def test_healthy_conditions_in_the_report_order():
    from pipeline.soak.run import REAL, healthy_conditions

    sim = _healthy_flights(["s0"], n=10)
    t, m = _healthy_flights(["a", "b", "c"], n=10)
    m["fault_motor"] = [0, 2, 0]
    real_t, real_m = _healthy_flights(["q", "h"], n=10)
    real_m["n_motors"] = [4, 6]
    data = healthy_conditions(sim, {"heavy": {"table": t, "meta": m}}, (real_t, real_m), n_motors=6)
    assert list(data) == ["simulated", "heavy", REAL]
    assert data["simulated"] is sim
    assert sorted(data["heavy"][0]["flight_id"].unique()) == ["a", "c"]
    assert list(data["heavy"][1]["flight_id"]) == ["a", "c"]
    assert list(data[REAL][1]["flight_id"]) == ["h"] and set(data[REAL][0]["flight_id"]) == {"h"}
    # no real log of the detector's motor count: no condition for them
    assert list(healthy_conditions(sim, None, (real_t, real_m[real_m["n_motors"] == 4]), n_motors=6)) == ["simulated"]


def test_rule_variants_are_checked():
    from pipeline.soak.run import rule_variants

    assert rule_variants([[5, 0.85], [6.0, 0.7]]) == [(5, 0.85), (6, 0.7)]
    assert rule_variants(None) == [] and rule_variants([]) == []
    for bad in ([[0, 0.5]], [[5, 1.2]], [[5.5, 0.5]], [[5]], [5]):
        with pytest.raises(ParamError, match="soak.rule_variants"):
            rule_variants(bad)


def test_score_conditions_scores_the_detector_and_every_baseline_per_condition():
    """The detector as score_runtime scores it, each baseline's verdicts on the normalised windows
    as score_windows does, a failing baseline reported, and the same report for any worker count."""
    from hexfdi_runtime import Detector
    from pipeline.prep.windowing import Context, Normalizer, make_windows
    from pipeline.soak.run import MODEL, score_conditions, worst_case
    from pipeline.soak.scoring import score_runtime, score_windows

    det = Detector.load("tests/data/monitor/detector.npz")
    data = {"simulated": _healthy_flights(["s0", "s1"]), "heavy": _healthy_flights(["h0"], seed=4)}
    norm = Normalizer(np.zeros(6), np.ones(6))
    baselines = {"always_2": _Always(2), "broken": _Broken()}
    alarm = {"k": 3, "min_probability": 0.85}
    seen = []
    runs = [score_conditions(det, baselines, data, norm, det.P, Context(), alarm, MISSION, 0.95, workers=w,
                             progress=lambda c, r: seen.append(c)) for w in (1, 2)]
    assert seen == ["simulated", "heavy"] * 2
    a, b = runs
    assert a.report == b.report and list(a.seconds) == [MODEL, "always_2", "broken"]
    rep = a.report
    assert list(rep["models"]) == [MODEL, "always_2", "broken"]
    assert rep["models"]["broken"] == {"error": "ValueError: boom"}
    assert rep["alarm"]["k"] == int(det.alarm_config["k"]) and rep["confidence"] == 0.95
    for cond, (table, meta) in data.items():
        assert rep["models"][MODEL]["conditions"][cond] == score_runtime(det, table, meta, cond, MISSION, 0.95)
        w = make_windows(table, meta["flight_id"], det.P)
        want = score_windows(np.full(len(w), 2), w.flight, w.step, w.t, meta, cond, MISSION, 3, 0.95,
                             det.startup_steps)
        assert rep["models"]["always_2"]["conditions"][cond] == want
        assert rep["conditions"][cond] == {"flights": want["flights"], "hours": want["hours"]}
    # motor 2 named in every window after the start-up hold: one event per flight
    assert rep["models"]["always_2"]["all"]["false_alarms"] == 3
    assert len(a.shipped_scans) == 3
    case = worst_case(det, rep, data)
    assert case["k"] == int(det.alarm_config["k"]) and case["title"].startswith("soak, ")
    assert len(case["t_windows"]) == len(case["cls"]) == len(case["run"])


def test_worst_case_is_the_first_false_alarm_and_none_without_flights(tmp_path):
    from pipeline.reports.figures import soak_figure
    from pipeline.soak.run import MODEL, worst_case

    class Det:
        P, alarm_config = 3, {"k": 5}

        def scan_arrays(self, signals, exact_probability=False):
            n = len(signals) - self.P
            return type("S", (), {"cls": np.zeros(n, int), "run": np.zeros(n, int)})()

    data = {"simulated": _healthy_flights(["s0", "s1"], n=20)}
    ev = {"flight_id": "s1", "t_s": 0.2, "motor": 4}
    rep = {"models": {MODEL: {"conditions": {"simulated": {"events": [ev], "longest_run": 5,
                                                            "longest_at": {"flight_id": "s0", "t_s": 0.1}}}}}}
    case = worst_case(Det(), rep, data)
    assert case["title"] == "soak, simulated, s1: false alarm, motor 4 named at t = 0.20 s"
    assert case["t_mark_s"] == 0.2 and len(case["t"]) == 20 and case["rates"].shape == (20, 3)
    rep["models"][MODEL]["conditions"]["simulated"]["events"] = []
    assert worst_case(Det(), rep, data)["title"].endswith("no false alarm; longest run 5 of k 5 ends at t = 0.10 s")
    assert worst_case(Det(), {"models": {MODEL: {"conditions": {}}}}, {}) is None
    soak_figure(None, tmp_path / "w.png")                     # no flight scored: a figure that says so
    assert (tmp_path / "w.png").stat().st_size > 0
