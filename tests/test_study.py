"""The robustness study's pure pieces: variants checked against params.yaml, the `dvc exp run`
arguments, a row from an experiment's reports, the table. The study run itself (real DVC
experiments) is in tests/test_headline_e2e.py."""

from __future__ import annotations

import pytest

from pipeline.common.errors import ParamError
from pipeline.ops.study import check_variants, exp_run_args, study_row, table_md

PARAMS = {"window": {"P": 3, "inputs": "rate_errors", "context": {"error_tau_s": [0.1, 0.5], "noise_tau_s": [1.0]}},
          "alarm": {"k": 5, "min_probability": 0.85}, "fit": {"max_depth": None}, "study": {"variants": {}}}


def test_variants_are_checked_against_the_params_and_mappings_set_key_by_key():
    v = check_variants({"default": {}, "no_context": {"window.context": {"error_tau_s": [], "noise_tau_s": []}},
                        "k4": {"alarm.k": 4}, "none": None}, PARAMS)
    assert v["default"] == [] and v["none"] == [] and v["k4"] == [("alarm.k", 4)]
    assert v["no_context"] == [("window.context.error_tau_s", []), ("window.context.noise_tau_s", [])]
    with pytest.raises(ParamError, match=r"study.variants.v.alarm.kk.*not a param"):
        check_variants({"v": {"alarm.kk": 4}}, PARAMS)
    with pytest.raises(ParamError, match=r"study.variants.v.study.variants"):
        check_variants({"v": {"study.variants": {}}}, PARAMS)
    with pytest.raises(ParamError, match="DVC experiment name"):
        check_variants({"bad name": {}}, PARAMS)
    with pytest.raises(ParamError, match="non-empty mapping"):
        check_variants([], PARAMS)
    with pytest.raises(ParamError, match="study.variants.v"):
        check_variants({"v": [1, 2]}, PARAMS)


def test_exp_run_arguments_name_the_experiment_and_set_each_param():
    args = exp_run_args("mixed", [("window.P", 5), ("alarm.min_probability", 0.9), ("window.context.error_tau_s", []),
                                  ("window.context.noise_tau_s", [1.0, 2.0]), ("fit.max_depth", None),
                                  ("window.inputs", "rates_and_setpoints"), ("x.flag", True), ("x.s", "a b")])
    assert args[:5] == ["exp", "run", "--temp", "-n", "study-mixed"]
    assert args[5::2] == ["-S"] * 8
    assert args[6::2] == ["window.P=5", "alarm.min_probability=0.9", "window.context.error_tau_s=[]",
                          "window.context.noise_tau_s=[1.0,2.0]", "fit.max_depth=null",
                          "window.inputs=rates_and_setpoints", "x.flag=true", "x.s='a b'"]
    assert exp_run_args("default", []) == ["exp", "run", "--temp", "-n", "study-default"]


def test_a_row_comes_from_the_experiments_reports():
    head = {"bacc_test": 0.96, "bacc_fresh": 0.94, "bacc_ood": 0.97, "right_motor": 1.0, "delay_ms": 190.0,
            "fa_per_h": 0.0, "real_fa": 0, "soak_fa": 1, "soak_h": 10.2, "p50_us": 22.0}
    gen = {"ood": {"a": {"models": {"lstm_rf": {"balanced_accuracy": 0.95}}},
                   "b": {"models": {"lstm_rf": {"balanced_accuracy": 0.99}, "svm": {"balanced_accuracy": 0.1}}}}}
    soak = {"alarm": {"k": 5}, "models": {"lstm_rf": {"all": {"longest_run": 3}}}}
    r = study_row(head, gen, soak)
    assert r["drop"] == pytest.approx(-0.01) and r["ood_worst"] == 0.95
    assert r["soak_longest_run"] == 3 and r["k"] == 5 and r["delay_ms"] == 190.0
    empty = study_row({}, None, None)
    assert empty["drop"] is None and empty["ood_worst"] is None and empty["soak_longest_run"] is None
    md = table_md({"k4": r, "x": empty}, {"k4": [("alarm.k", 4)]}, {"broken": "dvc exp run failed (exit 1): boom"})
    assert "| k4 | alarm.k=4 | 0.960 | 0.940 | 0.970 | -0.010 | 0.950 | 1.00 | 190 | 0 | 1 (10.20 h) | 3 (5) |" in md
    assert "| x | (the default) | n/a |" in md
    assert "- broken: dvc exp run failed (exit 1): boom" in md


def test_each_value_reaches_the_experiments_params_as_it_was_written(tmp_path):
    """The -S strings through DVC's own override code into a params.yaml, read back as the stages
    read it: numbers (1e-05 included), lists, null, booleans and awkward strings arrive unchanged."""
    import yaml
    from dvc.utils.hydra import apply_overrides

    from pipeline.common.params import load_params

    values = {"lr": 1e-05, "neg": -3, "big": 1e16, "p": 0.85, "lst": [0.1, 0.5, 2.0], "empty": [], "none": None,
              "flag": False, "word": "rates_and_setpoints", "kw": "null", "yesword": "yes", "spaced": "a b, c=d",
              "quote": "it's", "slash": "a\\", "interp": "${oc.env:HOME}", "nested": [[1, 2], ["x"]]}
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump({"x": {k: 0 for k in values}}))
    args = exp_run_args("v", [(f"x.{k}", v) for k, v in values.items()])
    apply_overrides(str(path), args[6::2])
    assert load_params(path)["x"] == values


def test_variants_never_move_the_shipped_champion_and_bad_values_fail_before_any_run():
    args = exp_run_args("k4", [("alarm.k", 4)], model_name="hexfdi-detector")
    assert args[-2:] == ["-S", "track.model_name=hexfdi-detector-study"]
    own = exp_run_args("t", [("track.model_name", "mine")], model_name="hexfdi-detector")
    assert own.count("-S") == 1 and own[-1] == "track.model_name=mine"
    with pytest.raises(ParamError, match="study.variants.v"):
        check_variants({"v": {"alarm.k": {1, 2}}}, PARAMS)                # a set cannot be passed to -S
    with pytest.raises(ParamError, match="empty mapping"):
        check_variants({"v": {"window.context": {}}}, PARAMS)
    for bad in ("x.", "a..b", "x.lock"):
        with pytest.raises(ParamError, match="DVC experiment"):
            check_variants({bad: {}}, PARAMS)
