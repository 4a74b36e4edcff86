"""Stage parameter blocks: an unknown or bad key is a clear error naming it."""

from __future__ import annotations

import pytest

from pipeline.common.errors import ParamError
from pipeline.common.params import build, check_keys, load_params, require, require_all
from pipeline.evaluation.alarm import alarm_block
from pipeline.models.hybrid import LstmForestDetector
from pipeline.models.lstm import LstmForecaster


def test_unknown_key_names_the_parameter():
    with pytest.raises(ParamError) as exc:
        build(LstmForecaster, {"hidden_size": 8, "hiden": 3}, "pretrain")
    assert exc.value.name == "pretrain.hiden" and "hidden_size" in str(exc.value)
    with pytest.raises(ParamError, match=r"fit\.trees"):
        build(LstmForestDetector, {"trees": 3}, "fit", forecaster=None)
    with pytest.raises(ParamError, match=r"pretrain\.lr"):
        build(LstmForecaster, {"lr": -1.0}, "pretrain")
    assert check_keys({"k": 3}, ["rule", "k"], "alarm") == {"k": 3}
    with pytest.raises(ParamError, match=r"alarm\.kk"):
        check_keys({"kk": 3}, ["rule", "k"], "alarm")


def test_the_projects_params_build(tmp_path):
    params = load_params()
    build(LstmForecaster, params["pretrain"], "pretrain")
    bad = tmp_path / "params.yaml"
    bad.write_text("simulate: [1, 2\n")
    with pytest.raises(ParamError, match="not valid YAML"):
        load_params(bad)


def test_the_params_are_the_current_folders_even_when_dvc_root_names_another(tmp_path, monkeypatch):
    """`dvc exp run --temp` runs the stages in <repo>/.dvc/tmp/exps/<copy> with the experiment's
    params.yaml while $DVC_ROOT names the workspace: the copy's params are the ones that count."""
    from pipeline.common.params import load_params, repo_root

    work = tmp_path / "repo"
    copy = work / ".dvc" / "tmp" / "exps" / "tmp1"
    copy.mkdir(parents=True)
    (work / "params.yaml").write_text("alarm: {k: 5}\n")
    (copy / "params.yaml").write_text("alarm: {k: 6}\n")
    monkeypatch.setenv("DVC_ROOT", str(work))
    monkeypatch.chdir(copy)
    assert repo_root() == copy.resolve() and load_params()["alarm"]["k"] == 6
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)                  # no params.yaml upwards: DVC's root
    assert repo_root() == work.resolve() and load_params()["alarm"]["k"] == 5


def test_require_names_the_missing_key():
    assert require({"k": 5, "x": None}, "x", "alarm") is None
    with pytest.raises(ParamError) as exc:
        require({"k": 5}, "min_probability", "alarm")
    assert exc.value.name == "alarm.min_probability" and "missing" in str(exc.value)
    with pytest.raises(ParamError, match=r"ingest\.ulog\.max_gap_s"):
        require_all({"sample_rate_hz": 50.0}, ["sample_rate_hz", "max_gap_s"], "ingest.ulog")


def test_alarm_block_is_the_whole_rule_of_the_params():
    params = load_params()
    assert alarm_block(params) == params["alarm"]
    assert alarm_block(params)["k"] == 5
    for key in ("rule", "k", "min_probability", "startup_s"):
        with pytest.raises(ParamError, match=rf"alarm\.{key}"):
            alarm_block({"alarm": {k: v for k, v in params["alarm"].items() if k != key}})
    with pytest.raises(ParamError, match=r"alarm\.kk"):
        alarm_block({"alarm": {**params["alarm"], "kk": 1}})
    with pytest.raises(ParamError, match=r"alarm"):
        alarm_block({"alarm": {**params["alarm"], "k": 0}})


def test_a_stage_refuses_a_block_with_a_missing_key(tmp_path, monkeypatch):
    """The window stage reads window.seed from params.yaml, never a default of its own."""
    import yaml

    from pipeline.stages import window

    params = load_params()
    del params["window"]["seed"]
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    monkeypatch.delenv("DVC_ROOT", raising=False)
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ParamError, match=r"window\.seed"):
        window.main()


def test_no_params_file_is_an_error_naming_it_and_the_folder(tmp_path, monkeypatch):
    monkeypatch.delenv("DVC_ROOT", raising=False)
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ParamError) as exc:
        load_params()
    assert exc.value.name == str(tmp_path / "params.yaml") and str(tmp_path) in exc.value.problem
    assert load_params(required=False) == {}
    with pytest.raises(ParamError, match="params file not found"):
        load_params(tmp_path / "other.yaml", required=False)   # a file named explicitly must exist
    from pipeline.stages import fit

    with pytest.raises(ParamError, match="params file not found"):
        fit.main()


@pytest.mark.parametrize("path", [("simulate", "timing", "log_hz"), ("ingest", "ulog", "sample_rate_hz"),
                                  ("validate", "sample_rate_hz")])
def test_a_grid_rate_other_than_the_detectors_is_refused(tmp_path, path):
    import yaml

    from hexfdi_runtime import SAMPLE_RATE_HZ

    params = load_params()
    node = params
    for key in path[:-1]:
        node = node[key]
    assert node[path[-1]] == SAMPLE_RATE_HZ == 50.0
    node[path[-1]] = 100.0
    f = tmp_path / "params.yaml"
    f.write_text(yaml.safe_dump(params))
    with pytest.raises(ParamError, match="50 Hz grid") as exc:
        load_params(f)
    assert exc.value.name == ".".join(path)


def test_the_grid_rate_is_the_runtimes():
    """The pipeline's leaf constant and the vehicle runtime's own copy are one number."""
    import hexfdi_runtime
    from pipeline.common.grid import SAMPLE_RATE_HZ

    assert SAMPLE_RATE_HZ == hexfdi_runtime.SAMPLE_RATE_HZ == 50.0
