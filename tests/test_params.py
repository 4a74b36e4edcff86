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
