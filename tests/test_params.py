"""Stage parameter blocks: an unknown or bad key is a clear error naming it."""

from __future__ import annotations

import pytest

from pipeline.errors import ParamError
from pipeline.models.hybrid import LstmForestDetector
from pipeline.models.lstm import LstmForecaster
from pipeline.params import build, check_keys, load_params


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
    from pipeline.params import load_params, repo_root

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
