"""The robustness study's pieces: overrides, one tiny variant trained and scored, the summary."""

from __future__ import annotations

import pytest

from pipeline.errors import ParamError
from pipeline.generalization import flights_table
from pipeline.sim.dataset import simulate_dataset
from pipeline.study import apply_overrides, real_log_scores, score_variant, summarize, train_variant

BASE = {"window": {"P": 3, "inputs": "rates_and_setpoints"}, "pretrain": {"hidden_size": 8, "max_epochs": 1, "batch_size": 64, "threads": 1},
        "fit": {"n_estimators": 5, "n_jobs": 1, "seed": 0}, "augment": {"train_level": 0.0, "train_copies": 0},
        "alarm": {"k": 3}}


def test_overrides_change_one_choice_and_refuse_unknown_keys():
    p = apply_overrides(BASE, {"pretrain.hidden_size": 16, "alarm.k": 5}, "v")
    assert p["pretrain"]["hidden_size"] == 16 and p["alarm"]["k"] == 5 and BASE["pretrain"]["hidden_size"] == 8
    with pytest.raises(ParamError, match="study.variants.v.simulate.seed"):
        apply_overrides(BASE, {"simulate.seed": 1}, "v")


def test_a_tiny_variant_trains_scores_and_summarizes(quick_sim):
    train, _ = flights_table(simulate_dataset(quick_sim, None, flights=14, seed=1, progress=False))
    test, _ = flights_table(simulate_dataset(quick_sim, None, flights=7, seed=2, progress=False))
    shifted, _ = flights_table(simulate_dataset(quick_sim, None, flights=7, seed=3, progress=False))
    for P in (3, 5):
        p = apply_overrides(BASE, {"window.P": P, "augment.train_level": 0.3, "augment.train_copies": 1}, "v")
        det, norm, got_P, ctx = train_variant(p, train, sorted(train["flight_id"].unique()))
        assert got_P == P
        scores = score_variant(det, norm, P, {"in_distribution": test, "ood": shifted}, 7, {"k": 3}, ctx)
        assert set(scores) == {"in_distribution", "ood"}
        assert 0.0 <= scores["ood"]["balanced_accuracy"] <= 1.0 and scores["ood"]["faulty_flights"] == 6
        faulty = test[test["flight_id"].isin(test.loc[test["label"] > 0, "flight_id"].unique())]
        loose = real_log_scores(det, norm, P, faulty, {"k": 1, "min_probability": 0.0}, ctx)
        strict = real_log_scores(det, norm, P, faulty, {"k": 10**6}, ctx)
        assert loose["airborne_minutes"] == pytest.approx(strict["airborne_minutes"]) and loose["airborne_minutes"] > 0
        assert loose["false_alarm_flights"] >= 1 and strict["false_alarm_flights"] == 0   # k 1: any motor verdict
        assert strict["longest_run"] == loose["longest_run"] >= 1
    row = summarize({"v": scores})["v"]
    assert row["drop"] == pytest.approx(row["in_distribution_balanced_accuracy"] - row["ood_mean_balanced_accuracy"])
    assert row["ood_worst_balanced_accuracy"] == scores["ood"]["balanced_accuracy"]


def test_the_fresh_in_distribution_set_is_not_an_ood_set():
    m = lambda ba: {"balanced_accuracy": ba, "right_motor_rate": 1.0, "detection_delay_steps_median": 5.0,
                    "false_alarms_per_hour": 0.0}
    row = summarize({"v": {"in_distribution": m(0.9), "in_distribution_fresh": m(0.8), "a": m(0.7), "b": m(0.5)}})["v"]
    assert row["in_distribution_fresh_balanced_accuracy"] == 0.8
    assert row["ood_mean_balanced_accuracy"] == pytest.approx(0.6) and row["ood_worst_balanced_accuracy"] == 0.5
    assert row["drop"] == pytest.approx(0.3)
