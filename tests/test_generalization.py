"""Out-of-distribution sets: each differs from training in the settings it claims, and only in them;
the per-set scoring of window predictions."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.common.errors import ParamError
from pipeline.common.params import load_params
from pipeline.evaluation.generalization import flights_table, resolve_set
from pipeline.evaluation.generalization_scores import evaluate_windows
from pipeline.sim.airframes import airframe_from_params
from pipeline.sim.config import sim_config_from_params


def test_every_default_ood_set_shifts_what_it_claims_and_nothing_else():
    params = load_params()
    sim, afs = params["simulate"], params["airframes"]
    sets = params["generalize"]["sets"]
    assert len(sets) >= 5
    for name, shift in sets.items():
        s_sim, s_afs, changed = resolve_set(sim, afs, shift, name)
        claimed = sorted(set(shift.get("scale", {})) | set(shift.get("set", {})))
        assert changed == claimed, name
        # the simulator really sees the shifted values (config objects, not only the dicts)
        cfg, base = sim_config_from_params(s_sim), sim_config_from_params(sim)
        af, base_af = airframe_from_params(sim["airframe"], s_afs), airframe_from_params(sim["airframe"], afs)
        for path in changed:
            root, *rest = path.split(".")
            if root == "airframe":
                assert getattr(af, rest[-1]) != getattr(base_af, rest[-1]), path
            else:
                section, key = rest
                assert getattr(getattr(cfg, section), key) != getattr(getattr(base, section), key), path
    # the training params themselves are untouched
    assert load_params()["simulate"] == sim and load_params()["airframes"] == afs


def test_scale_and_set_semantics_and_bad_shifts():
    sim = {"airframe": "a", "sensors": {"noise": 1.0}, "control": {"rate_p": [0.1, 0.2, 0.3]}}
    afs = {"a": {"mass_kg": 2.0, "tau_up_s": 0.01}}
    s, a, changed = resolve_set(sim, afs, {"scale": {"airframe.mass_kg": 1.5, "simulate.control.rate_p": 2.0},
                                           "set": {"simulate.sensors.noise": 3.0}})
    assert a["a"]["mass_kg"] == 3.0 and s["control"]["rate_p"] == [0.2, 0.4, 0.6] and s["sensors"]["noise"] == 3.0
    assert changed == ["airframe.mass_kg", "simulate.control.rate_p", "simulate.sensors.noise"]
    assert afs["a"]["mass_kg"] == 2.0  # inputs not modified
    for bad, match in (({"scale": {"airframe.nope": 2}}, "no such setting"), ({"scale": {"mass_kg": 2}}, "starts with"),
                       ({"shift": {}}, "unknown keys"), ({"scale": {"simulate.airframe": 2}}, "cannot scale")):
        with pytest.raises(ParamError, match=match):
            resolve_set(sim, afs, bad)
    assert resolve_set(sim, afs, {"set": {"airframe.mass_kg": 2.0}})[2] == []   # no change is visible


def test_evaluate_windows_counts_flights_delays_and_false_alarms():
    # flight a: healthy 100 windows, one 3-window false alarm; flight b: motor 2 from window 50
    y = np.r_[np.zeros(100), np.zeros(50), np.full(50, 2)].astype(int)
    pred = y.copy()
    pred[10:13] = 1
    pred[150:152] = 0  # detected 2 steps late, latched at step 54 (3 in a row from 52)
    flight = np.r_[np.full(100, "a"), np.full(100, "b")]
    step = np.r_[np.arange(100), np.arange(100)]
    r = evaluate_windows(y, pred, np.ones(200), flight, step, 7, {"k": 3})
    assert r["right_motor_rate"] == 1.0 and r["faulty_flights"] == 1
    assert r["detection_delay_steps_median"] == 4.0
    assert r["false_alarm_flights"] == 1
    assert r["false_alarms_per_hour"] == pytest.approx(1 / (150 / 50 / 3600))


def test_flights_table_keeps_the_airborne_rows(quick_sim):
    from pipeline.sim.dataset import simulate_dataset

    res = simulate_dataset(quick_sim, None, flights=2, fault_motor=0, progress=False)
    table, meta = flights_table(res)
    for r in res:
        rows = table[table["flight_id"] == r.spec.flight_id]
        assert rows["t"].min() >= r.liftoff_s - 1e-9 and len(rows) < len(r.t_s)
    assert list(meta["flight_id"]) == [r.spec.flight_id for r in res]


def test_test_sets_are_simulated_saved_and_read_back(quick_sim, tmp_path):
    import pandas as pd

    from pipeline.evaluation.generalization import FRESH, load_test_sets, save_test_sets, simulate_test_sets

    afs = load_params()["airframes"]
    g = {"seed": 99, "flights": 7, "in_distribution_flights": 7,
         "sets": {"heavy": {"scale": {"airframe.mass_kg": 1.4}, "note": "40 % heavier"}}}
    sets = simulate_test_sets(quick_sim, afs, g)
    assert list(sets) == [FRESH, "heavy"]
    assert sets[FRESH]["changed"] == [] and sets["heavy"]["changed"] == ["airframe.mass_kg"]
    # the same seed and flight index: the heavy set's flights are the fresh set's twins, one setting apart
    assert sets[FRESH]["meta"]["mission"].tolist() == sets["heavy"]["meta"]["mission"].tolist()
    assert not sets[FRESH]["table"].equals(sets["heavy"]["table"])
    save_test_sets(sets, tmp_path / "sets")
    back = load_test_sets(tmp_path / "sets")
    assert list(back) == list(sets) and back["heavy"]["note"] == "40 % heavier" and back["heavy"]["flights"] == 7
    pd.testing.assert_frame_equal(back["heavy"]["table"], sets["heavy"]["table"])
    with pytest.raises(ParamError, match="generalize.seed"):
        simulate_test_sets(quick_sim, afs, {**g, "seed": quick_sim["seed"]})
    with pytest.raises(ParamError, match="shifts nothing"):
        simulate_test_sets(quick_sim, afs, {**g, "sets": {"same": {"scale": {"airframe.mass_kg": 1.0}}}})
    with pytest.raises(ParamError, match="in_distribution_flights"):
        simulate_test_sets(quick_sim, afs, {**g, "in_distribution_flights": -1})
