"""Per-flight work in parallel (pipeline/common/parallel.py): the ``parallel`` params block, and simulate
and ingest giving the same flights in this process, in local worker processes and on a Dask
cluster (a ``LocalCluster`` of two worker processes here)."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from conftest import QUICK_SIM, merged

from pipeline.common import parallel as par
from pipeline.common.errors import ParamError
from pipeline.common.parallel import ParallelConfig, map_tasks
from pipeline.prep.ingest import ingest_folder, tidy_meta
from pipeline.sim.dataset import simulate_dataset, write_dataset
from pipeline.sources.ulog import read_ulog_paths

ULOG = Path(__file__).parent / "data" / "ulog" / "pyulog_sample_px4_events.ulg"

# ~2.3 s flights of every mission at a 100 Hz control loop, in batches of 2 flights (so that
# there are tasks to share out): 5 flights simulate in ~0.5 s.
TINY_SIM = merged(QUICK_SIM, {
    "batch_size": 2,
    "mission": {"altitude_m": [1.0, 1.5], "hover_settle_s": 0.2, "onset_s": [0.2, 0.8], "post_fault_s": 0.4,
                "weights": {"hover": 1.0, "waypoints": 1.0, "yaw_turns": 1.0}},
    "timing": {"physics_hz": 200.0, "rate_loop_hz": 100.0, "log_hz": 50.0},
})
LOCAL1, LOCAL2 = ParallelConfig(n_jobs=1), ParallelConfig(n_jobs=2)


@pytest.fixture(scope="module")
def dask_address():
    """A Dask cluster of two single-threaded worker processes; its scheduler's address."""
    import distributed

    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  worker_dashboard_address=None) as cluster:
        yield cluster.scheduler_address


# ------------------------------------------------------------------------------------- params

def test_defaults_and_the_project_params():
    assert ParallelConfig.from_params(None) == ParallelConfig.from_params({}) == ParallelConfig("local", 2, None)
    project = yaml.safe_load((Path(__file__).parents[1] / "params.yaml").read_text())
    assert ParallelConfig.from_params(project["parallel"]) == ParallelConfig("local", 2, None)
    cfg = ParallelConfig.from_params({"backend": "dask", "scheduler_address": "tcp://10.0.0.5:8786", "n_jobs": 8})
    assert (cfg.backend, cfg.n_jobs, cfg.scheduler_address) == ("dask", 8, "tcp://10.0.0.5:8786")
    assert ParallelConfig(n_jobs=1).runs_here(5) and LOCAL2.runs_here(1) and not LOCAL2.runs_here(2)
    assert not cfg.runs_here(1)  # dask: always on the cluster


@pytest.mark.parametrize("block, name, problem", [
    ({"backend": "spark"}, "parallel.backend", "must be one of local, dask, got 'spark'"),
    ({"n_jobs": 0}, "parallel.n_jobs", "whole number >= 1"),
    ({"n_jobs": 1.5}, "parallel.n_jobs", "whole number >= 1"),
    ({"n_jobs": True}, "parallel.n_jobs", "whole number >= 1"),
    ({"n_jobs": "2"}, "parallel.n_jobs", "whole number >= 1"),
    ({"backend": "dask"}, "parallel.scheduler_address", "backend dask needs the scheduler's address"),
    ({"backend": "dask", "scheduler_address": ""}, "parallel.scheduler_address", "Dask scheduler's address"),
    ({"scheduler_address": 8786}, "parallel.scheduler_address", "Dask scheduler's address"),
    ({"workers": 2}, "parallel.workers", "unknown key (known: backend, n_jobs, scheduler_address)"),
    ("local", "parallel", "must be a mapping"),
])
def test_bad_params_name_the_key(block, name, problem):
    with pytest.raises(ParamError) as exc:
        ParallelConfig.from_params(block)
    assert exc.value.name == name and problem in exc.value.problem, str(exc.value)


def test_unreachable_scheduler_is_a_param_error(monkeypatch):
    monkeypatch.setattr(par, "CONNECT_TIMEOUT_S", 0.5)
    cfg = ParallelConfig(backend="dask", scheduler_address="tcp://127.0.0.1:9")  # discard port: nothing listens
    with pytest.raises(ParamError, match=r"parallel\.scheduler_address.*cannot reach a Dask scheduler"):
        map_tasks(abs, [-1, -2], cfg)


def test_map_tasks_keeps_the_order():
    items = list(range(-20, 0))
    assert map_tasks(abs, items, None) == map_tasks(abs, items, LOCAL2) == [abs(i) for i in items]
    assert map_tasks(abs, iter(items), LOCAL2) == [abs(i) for i in items]  # no len(): still fine
    assert map_tasks(abs, [], LOCAL2) == []


def test_tasks_run_in_single_threaded_worker_processes(dask_address):
    def where(_):  # pickled by value (cloudpickle): the workers need not import this test module
        import os

        from threadpoolctl import threadpool_info

        return os.getpid(), max([p["num_threads"] for p in threadpool_info()] or [1])

    here = os.getpid()
    assert {pid for pid, _ in map_tasks(where, range(4), LOCAL1)} == {here}
    local = map_tasks(where, range(4), LOCAL2)
    assert here not in {pid for pid, _ in local} and {threads for _, threads in local} == {1}
    dask = map_tasks(where, range(4), ParallelConfig(backend="dask", scheduler_address=dask_address))
    assert here not in {pid for pid, _ in dask} and {threads for _, threads in dask} == {1}


# ------------------------------------------------------------------------------------- simulate

def _assert_same_flights(a, b):
    assert [r.spec for r in a] == [r.spec for r in b]
    for x, y in zip(a, b):
        for name in ("t_s", "rates_rad_s", "rates_sp_rad_s", "label", "pos_m", "rotor_w_rad_s", "u", "on_ground"):
            np.testing.assert_array_equal(getattr(x, name), getattr(y, name), err_msg=f"{x.spec.flight_id} {name}")
        assert (x.end_reason, x.end_s, x.liftoff_s) == (y.end_reason, y.end_s, y.liftoff_s)


def test_simulate_same_flights_in_worker_processes():
    serial = simulate_dataset(TINY_SIM, flights=5, progress=False)  # batches of 2, 2 and 1, here
    assert len({r.spec.mission for r in serial}) == 3
    _assert_same_flights(serial, simulate_dataset(TINY_SIM, flights=5, parallel=LOCAL1))
    _assert_same_flights(serial, simulate_dataset(TINY_SIM, flights=5, parallel=LOCAL2))  # two processes


# ------------------------------------------------------------------------------------- ingest

def _user_folder(folder: Path) -> Path:
    """A raw folder as a user keeps it: a ULog, a CSV flight, labels.csv and two broken files."""
    folder.mkdir(parents=True)
    shutil.copy(ULOG, folder / "events.ulg")
    n = 300
    pd.DataFrame({"t": np.arange(n) / 50.0, "roll_rate": np.sin(np.arange(n) / 9.0), "pitch_rate": 0.0,
                  "yaw_rate": 0.1, "roll_rate_sp": 0.0, "pitch_rate_sp": 0.0, "yaw_rate_sp": 0.0}
                 ).to_csv(folder / "bench_a.csv", index=False)
    (folder / "broken.ulg").write_bytes(b"ULog\x01\x12\x35garbage")
    (folder / "empty.csv").write_text("")
    (folder / "labels.csv").write_text("file,fault_motor,fault_onset_s\nevents.ulg,0,\nbench_a.csv,2,3.0\n")
    return folder


def _assert_same_ingest(a, b):
    pd.testing.assert_frame_equal(a.table, b.table)
    pd.testing.assert_frame_equal(tidy_meta(a.meta), tidy_meta(b.meta))
    assert a.quarantine == b.quarantine and a.warnings == b.warnings


def test_ingest_same_result_in_worker_processes(tmp_path):
    folder = _user_folder(tmp_path / "real")
    write_dataset(simulate_dataset(TINY_SIM, flights=3, progress=False), folder)  # + manifest.csv
    serial = ingest_folder(folder, {"ulog": {"airborne_only": True}})
    assert sorted(Path(q["file"]).name for q in serial.quarantine) == ["broken.ulg", "empty.csv"]
    assert len(serial.meta) == 5  # 3 simulated, bench_a, events
    _assert_same_ingest(serial, ingest_folder(folder, {"ulog": {"airborne_only": True}}, parallel=LOCAL2))


def test_ulog_quarantine_order_is_kept(tmp_path):
    """A folder's bad labels.csv is reported where the serial reader met it: after the logs
    read before it."""
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "broken.ulg").write_bytes(b"not a log")
    (tmp_path / "b").mkdir()
    shutil.copy(ULOG, tmp_path / "b" / "events.ulg")
    (tmp_path / "b" / "labels.csv").write_text("file,onset\nx,1\n")
    paths = [tmp_path / "a" / "broken.ulg", tmp_path / "b" / "events.ulg"]
    serial = read_ulog_paths(paths)
    assert [Path(q["file"]).relative_to(tmp_path).as_posix() for q in serial.quarantine] == \
        ["a/broken.ulg", "b/labels.csv"]
    _assert_same_ingest(serial, read_ulog_paths(paths, parallel=LOCAL2))


# ------------------------------------------------------------------------------------- the stages on Dask

def _run_stages(project: Path, parallel: dict, monkeypatch) -> tuple[pd.DataFrame, pd.DataFrame, dict]:
    """The simulate and ingest stages in ``project`` (tiny params; data/raw/real holds a user's
    folder): the flight table, its metadata and reports/ingest.json."""
    from pipeline.stages import ingest, simulate

    _user_folder(project / "data" / "raw" / "real")
    ingest_block = {"sim_dir": "data/raw/sim", "real_dir": "data/raw/real",
                    "ulog": {"sample_rate_hz": 50.0, "max_gap_s": 0.2, "airborne_only": True, "min_segment_s": 1.0}}
    params = {"parallel": parallel, "simulate": {**TINY_SIM, "format": "csv"}, "ingest": ingest_block}
    (project / "params.yaml").write_text(yaml.safe_dump(params))
    monkeypatch.chdir(project)  # the stages' paths are relative: the workers are elsewhere
    assert simulate.main() == 0 and ingest.main() == 0
    return (pd.read_parquet("data/interim/flights.parquet"), pd.read_parquet("data/interim/flights_meta.parquet"),
            json.loads(Path("reports/ingest.json").read_text()))


def test_simulate_and_ingest_stages_on_dask_give_the_local_flight_table(tmp_path, monkeypatch, dask_address):
    monkeypatch.delenv("DVC_ROOT", raising=False)
    local = _run_stages(tmp_path / "local", {"backend": "local", "n_jobs": 2}, monkeypatch)
    dask = _run_stages(tmp_path / "dask", {"backend": "dask", "scheduler_address": dask_address, "n_jobs": 2},
                       monkeypatch)
    table, meta, report = local
    assert set(meta["source"]) == {"sim", "csv", "ulog"} and len(meta) == 9  # 7 simulated flights, 4 batches
    assert sorted(Path(q["file"]).name for q in report["quarantine"]) == ["broken.ulg", "empty.csv"]
    pd.testing.assert_frame_equal(table, dask[0])
    pd.testing.assert_frame_equal(meta, dask[1])
    assert report == dask[2]
    # and the same as simulating in this process
    monkeypatch.chdir(tmp_path)
    sim = table[table["flight_id"].str.startswith("sim-")]
    here = simulate_dataset(TINY_SIM, progress=False)
    for r in here:
        rows = sim[sim["flight_id"] == r.spec.flight_id]
        air = r.t_s >= r.liftoff_s - 1e-9  # ingest keeps the airborne rows (the manifest's liftoff_s)
        np.testing.assert_array_equal(rows[["roll_rate", "pitch_rate", "yaw_rate"]].to_numpy(), r.rates_rad_s[air])
