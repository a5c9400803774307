"""Executors: chunking, local vs a real 2-worker LocalCluster, a worker killed mid-sweep."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import xarray as xr

import navtrade
from navtrade.config import ScenarioError
from navtrade.experiments import executors, plan
from navtrade.experiments.sweep import build_grid, parse_vary, run_sweep

FLIGHT = [{"duration_s": 100.0, "body_rate_dps": [0.0, 0.0, 0.9]}, {"duration_s": 50.0, "accel_mps2": [0.2, 0.0, 0.0]}]
FLIGHT_TOML = "[{duration_s=100.0, body_rate_dps=[0.0, 0.0, 0.9]}, {duration_s=50.0, accel_mps2=[0.2, 0.0, 0.0]}]"


def small_grid(runs=24, grades="50,150"):
    base = navtrade.load_scenario(overrides={"trajectory.phases": FLIGHT, "montecarlo.runs": runs})
    axes = parse_vary(["sm.interval_s=10,20,50", f"imu.grade={grades}"])
    return build_grid(base, axes, ["mems+sm", "vn+mems+sm"])


@pytest.fixture(scope="module")
def grid():
    return small_grid()


@pytest.fixture(scope="module")
def reference(grid):
    return run_sweep(grid)


def test_plan_covers_every_run_of_every_cell_once(grid):
    for target in (0.001, 0.01, 2.0, 1e6):
        chunks = plan.plan(grid, target)
        covered = np.zeros((len(grid.cells), 24), dtype=int)
        for chunk in chunks:
            keys = {plan.mc.ins_key(grid.cells[i].scenario) for i in chunk.cells}
            assert len(keys) == 1, "a chunk shares one free-INS computation"
            covered[list(chunk.cells), chunk.start:chunk.stop] += 1
        assert np.all(covered == 1)
        assert [c.id for c in chunks] == list(range(len(chunks)))
        assert plan.plan(grid, target) == chunks  # deterministic
    assert len(plan.plan(grid, 2.0)) == 2  # one per IMU grade: everything else shares the INS
    assert len(plan.plan(grid, 0.001)) > 20


def test_chunk_size_follows_the_cost_model():
    paper = navtrade.load_scenario(overrides={"montecarlo.runs": 250})
    grid = build_grid(paper, parse_vary(["sm.interval_s=10:400:10"]), ["mems+sm", "vn+mems+sm"])
    chunks = plan.plan(grid)
    costs = [c.cost_s for c in chunks]
    assert max(costs) <= 2 * plan.TARGET_CHUNK_S  # the first chunk of a run range also pays its INS
    assert np.median(costs) >= plan.TARGET_CHUNK_S / 3  # seconds, not milliseconds
    assert 2 < plan.estimate_s(chunks) < 60  # 250 INS runs at ~2 ms + 20 000 run-cells at ~0.2 ms (plan.UNIT_COST_S)


@pytest.mark.parametrize("target_s", [0.002, 2.0])
def test_local_is_independent_of_chunking(grid, reference, target_s):
    ds = executors.run(grid, target_s=target_s)
    xr.testing.assert_identical(ds, reference)


def test_local_progress_counts_cells(grid):
    seen = []
    executors.run(grid, target_s=0.002, progress=seen.append)
    assert sum(seen) == pytest.approx(len(grid.cells))


def test_executor_options_checked(grid):
    with pytest.raises(ScenarioError, match="--executor"):
        executors.run(grid, executor="spark")
    with pytest.raises(ScenarioError, match="only with --executor dask"):
        executors.run(grid, executor="local", workers=2)


def test_dask_unreachable_scheduler_is_a_clear_error(grid, monkeypatch):
    pytest.importorskip("distributed")
    monkeypatch.setattr(executors, "CONNECT_TIMEOUT_S", 1)
    with pytest.raises(ScenarioError, match="--scheduler"):
        executors.run(grid, executor="dask", scheduler="tcp://127.0.0.1:1")


def test_local_and_two_worker_localcluster_identical(grid, reference):
    pytest.importorskip("distributed")
    ds = executors.run(grid, executor="dask", workers=2, target_s=0.02)
    xr.testing.assert_identical(ds, reference)


@pytest.fixture(scope="module")
def cluster():
    distributed = pytest.importorskip("distributed")
    import logging

    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address="127.0.0.1:0", silence_logs=logging.CRITICAL) as cluster:
        yield cluster


def test_worker_killed_mid_sweep_completes_identically(cluster):
    from distributed import Client

    grid = small_grid(runs=240, grades="50,100,150")
    reference = executors.run(grid, target_s=0.05)
    chunks = plan.plan(grid, 0.05)
    assert len(chunks) >= 8
    with Client(cluster.scheduler_address) as client:
        pids = client.run(os.getpid)
        killed = []

        def kill_one_worker(done_cells):
            if not killed:  # after the first result: both workers hold chunks
                victim = sorted(pids.values())[0]
                os.kill(victim, signal.SIGKILL)
                killed.append(victim)

        ds = executors.run(grid, executor="dask", scheduler=cluster.scheduler_address, target_s=0.05,
                           progress=kill_one_worker)
        assert killed
        xr.testing.assert_identical(ds, reference)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and len(client.nthreads()) < 2:
            time.sleep(0.2)
        assert killed[0] not in client.run(os.getpid).values()  # the nanny started a new process


def test_cli_dask_embedded_cluster_matches_local(tmp_path):
    pytest.importorskip("distributed")
    args = ["sweep", "--set", f"trajectory.phases={FLIGHT_TOML}",
            "--vary", "sm.interval_s=10,50", "--model", "mems+sm", "--model", "vn+mems+sm", "--runs", "16", "--json"]
    local = subprocess.run([sys.executable, "-m", "navtrade", *args, "--out", str(tmp_path / "local.nc")],
                           capture_output=True, text=True, timeout=120)
    assert local.returncode == 0, local.stderr
    dask = subprocess.run([sys.executable, "-m", "navtrade", *args, "--executor", "dask", "--workers", "2",
                           "--chunk-s", "0.001", "--out", str(tmp_path / "dask.nc")],
                          capture_output=True, text=True, timeout=180)
    assert dask.returncode == 0, dask.stderr
    with xr.open_dataset(tmp_path / "local.nc") as a, xr.open_dataset(tmp_path / "dask.nc") as b:
        xr.testing.assert_identical(a.load(), b.load())
