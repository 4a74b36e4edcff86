"""make exps: the DVC experiments as a transposed table (numbers as rows, experiments as columns)
that fits an 80- and a 120-column terminal, on a recorded ``dvc exp show --json``."""

from __future__ import annotations

import dataclasses
import json
import subprocess
from pathlib import Path

import pytest

from pipeline.reports import exps
from pipeline.reports.exps import experiments, exps_table, format_value
from pipeline.reports.headline import HEADLINE_KEYS

SAMPLE = Path(__file__).parent / "data" / "exps" / "dvc_exp_show.json"
"""``dvc exp show --json`` (DVC 3.67) of a workspace, the baseline ``main`` and five experiments:
three that ran (one without the soak's numbers: DVC leaves nulls out), one queued (params, no
metrics) and one failed (no data, an error)."""


def _sample() -> list:
    return json.loads(SAMPLE.read_text())


def _blocks(table: str) -> list[list[str]]:
    body = table.split("\nnot shown:")[0].strip("\n")
    return [b.splitlines() for b in body.split("\n\n")]


def _cells(line: str) -> list[str]:
    return line.split()


def test_the_sample_has_the_shape_dvc_writes():
    from dvc.repo.experiments.serialize import ExpRange, ExpState, SerializableError, SerializableExp

    names = lambda cls: {f.name for f in dataclasses.fields(cls)}
    sample = _sample()
    for baseline in sample:
        assert set(baseline) == names(ExpState)
        for exp_range in baseline["experiments"] or []:
            assert set(exp_range) == names(ExpRange)
            for entry in exp_range["revs"]:
                assert set(entry) == names(ExpState)
                if entry["data"] is None:
                    assert set(entry["error"]) == names(SerializableError)
                else:
                    assert set(entry["data"]) == names(SerializableExp)
        assert set(baseline["data"]) == names(SerializableExp)


def test_experiments_in_dvcs_order_with_flat_metrics_and_params():
    cols, left_out = experiments(_sample())
    assert [c["name"] for c in cols] == ["workspace", "main", "queued-run (queued)", "oaken-tram",
                                         "study-alarm_k_plus_1", "rapid-hums"]
    assert [c["rev"] for c in cols] == ["-", "5052979", "9c1f2e3", "e4d5c6b", "7b8c9d0", "3a4b5c6"]
    assert left_out == ["broken-leaf (failed): failed to reproduce 'fit'"]
    main = cols[1]
    assert tuple(main["metrics"]) == HEADLINE_KEYS                      # one metrics file: plain keys
    assert main["params"]["fit.n_estimators"] == 30 and main["params"]["window.context.noise_tau_s"] == [1.0]
    assert cols[2]["metrics"] == {}                                      # queued: params only


def test_rows_are_the_headline_then_the_changed_params():
    table = exps_table(_sample(), width=120)
    [block] = _blocks(table)
    labels = [_cells(line)[0] for line in block if not line.startswith("-")]
    assert labels[:2] == ["Experiment", "rev"]
    assert labels[2:2 + len(HEADLINE_KEYS)] == list(HEADLINE_KEYS)
    # only the params that differ; no dependency hash, no timestamp
    assert labels[2 + len(HEADLINE_KEYS):] == ["alarm.k", "alarm.min_probability", "fit.n_estimators",
                                               "window.context.noise_tau_s"]
    rows = {_cells(line)[0]: _cells(line)[1:] for line in block}
    assert rows["soak_h"] == ["10.24", "10.24", "-", "-", "10.24", "10.24"]   # queued, and no soak numbers
    assert rows["npz_bytes"] == ["101203", "97777", "-", "97777", "97777", "101203"]
    assert rows["window.context.noise_tau_s"] == ["[1.0]", "[1.0]", "[1.0]", "[1.0,2.0]", "[1.0]", "[1.0]"]
    assert rows["alarm.k"] == ["5", "5", "5", "5", "6", "5"]
    assert table.endswith("not shown:\n  broken-leaf (failed): failed to reproduce 'fit'\n")


@pytest.mark.parametrize("width, n_blocks", [(80, 2), (120, 1), (200, 1)])
def test_fits_the_terminal_wrapping_experiments_into_blocks(width, n_blocks):
    table = exps_table(_sample(), width=width)
    assert max(map(len, table.splitlines())) <= width, table
    assert "…" not in table
    blocks = _blocks(table)
    assert len(blocks) == n_blocks, table
    names = [n for b in blocks for n in _cells(b[0].replace(" (queued)", "_(queued)"))[1:]]
    assert names == ["workspace", "main", "queued-run_(queued)", "oaken-tram", "study-alarm_k_plus_1", "rapid-hums"]
    first = [[_cells(line)[0] for line in b] for b in blocks]
    assert all(f == first[0] for f in first)                      # each block repeats every row name


def test_a_very_narrow_terminal_cuts_what_cannot_fit():
    table = exps_table(_sample(), width=30)
    assert max(map(len, table.splitlines())) <= 30, table
    assert len(_blocks(table)) == 6 and "study-alarm_…" in table and "window.context…" in table


def test_the_exact_table_of_two_commits():
    entry = lambda rev, name, n, ba: {
        "rev": rev, "name": name, "error": None, "experiments": None,
        "data": {"rev": rev, "timestamp": None, "deps": {}, "outs": {}, "meta": {},
                 "params": {"params.yaml": {"data": {"fit": {"n_estimators": n, "seed": 0}}}},
                 "metrics": {"reports/headline.json": {"data": {"npz_bytes": 97777, "bacc_test": ba}}}}}
    base = entry("0123456789abcdef0123456789abcdef01234567", "main", 30, 0.9638)
    base["experiments"] = [{"revs": [entry("89abcdef0123456789abcdef0123456789abcdef", "more-trees", 40, 0.97)],
                            "executor": None, "name": "more-trees"}]
    assert exps_table([base], width=80) == (
        "Experiment        main     more-trees\n"
        "rev               0123456  89abcde\n"
        "----------------  -------  ----------\n"
        "bacc_test         0.9638   0.97\n"
        "npz_bytes         97777    97777\n"
        "----------------  -------  ----------\n"
        "fit.n_estimators  30       40\n")
    # a second metrics file: its keys named with its path, the headline's as they are
    base["data"]["metrics"]["reports/other.json"] = {"data": {"x": {"y": 1.5}}}
    table = exps_table([base], width=80)
    assert "\nbacc_test " in table and "\nreports/other.json:x.y  1.5  " in table


def test_cell_formats():
    assert [format_value(v) for v in (None, True, 0.123456789, 97777, 190.0, [1.0, 2.0], {"a": 1}, "rates")] == \
        ["-", "true", "0.12346", "97777", "190", "[1.0,2.0]", '{"a":1}', "rates"]
    assert exps_table([], width=80) == "no experiments\n"


def test_main_runs_dvc_exp_show_json_with_the_options_given(monkeypatch, capsys):
    calls = []

    def run(cmd, **kw):
        calls.append(cmd)
        return subprocess.CompletedProcess(cmd, 0, stdout=SAMPLE.read_text(), stderr="")

    monkeypatch.setattr(exps.subprocess, "run", run)
    assert exps.main(["--width", "120", "-n", "3"]) == 0
    assert calls[0][1:] == ["-m", "dvc", "exp", "show", "--json", "-n", "3"]
    assert capsys.readouterr().out == exps_table(_sample(), width=120)

    failed = lambda cmd, **kw: subprocess.CompletedProcess(cmd, 255, stdout="", stderr="ERROR: not a dvc repo\n")
    monkeypatch.setattr(exps.subprocess, "run", failed)
    assert exps.main(["--width", "80"]) == 255
    assert "not a dvc repo" in capsys.readouterr().err
