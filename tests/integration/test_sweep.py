"""Sweeps: dataset contract, monotonicity, CLI outputs."""

import json

import numpy as np
import pytest
import xarray as xr
from typer.testing import CliRunner

import navtrade
from navtrade.cli import app
from navtrade.experiments import sweep

runner = CliRunner()


@pytest.fixture(scope="module")
def small(paper):
    return paper.with_overrides({"montecarlo.runs": 6})


def test_dataset_has_one_dimension_per_key_plus_model_with_units(small):
    grid = sweep.build_grid(small, {"sm.interval_s": [10, 50], "sm.accuracy_m": [10, 30, 50]}, ["mems+sm", "vn+mems+sm"])
    ds = sweep.run_sweep(grid)
    assert ds.mean_error_m.dims == ("sm.interval_s", "sm.accuracy_m", "model")
    assert ds.sizes == {"sm.interval_s": 2, "sm.accuracy_m": 3, "model": 2}
    for name in ("mean_error_m", "mean_error_x_m", "mean_error_y_m", "std_error_m", "rms_error_m", "max_error_m", "se_mean_error_m"):
        assert ds[name].attrs["units"] == "m" and np.isfinite(ds[name]).all()
    assert json.loads(ds.attrs["sweep_json"])["models"] == ["mems+sm", "vn+mems+sm"]
    one = navtrade.evaluate(small.with_overrides({"sm.interval_s": 50, "sm.accuracy_m": 30, "fusion.model": "vn+mems+sm"}))
    assert float(ds.mean_error_m.sel({"sm.interval_s": 50, "sm.accuracy_m": 30, "model": "vn+mems+sm"})) == one["mean_error_m"]


def test_sweeps_run_together_equal_each_run_alone(small):
    # overlapping grids (the cells of interval 20 s, SM 30 m are in both) and two IMU grades
    grids = [sweep.build_grid(small, {"sm.interval_s": [10, 20], "sm.accuracy_m": [30]}, ["mems+sm", "vn+mems+sm"]),
             sweep.build_grid(small.with_overrides({"sm.interval_s": 20}), {"imu.grade": [50, 150], "sm.accuracy_m": [30, 60]},
                              ["mems+sm"])]
    together = sweep.run_sweeps(grids)
    for grid, ds in zip(grids, together):
        xr.testing.assert_identical(ds, sweep.run_sweep(grid))  # bit for bit, attributes too


def test_error_grows_with_sm_accuracy_value_and_interval(small):
    grid = sweep.build_grid(small, {"sm.interval_s": [5, 10, 20, 40, 80], "sm.accuracy_m": [5, 20, 80, 320]}, ["mems+sm", "vn+mems+sm"])
    mean = sweep.run_sweep(grid).mean_error_m
    # common random numbers make each run's error a smooth function of the inputs
    assert (mean.diff("sm.accuracy_m") > 0).all()
    assert (mean.diff("sm.interval_s") > 0).all()


def test_spec_parsing():
    assert sweep.parse_spec("k", "10:50:10") == [10, 20, 30, 40, 50]
    assert sweep.parse_spec("k", "0.5:1.5:0.5") == [0.5, 1.0, 1.5]
    assert sweep.parse_spec("k", "10,50,150") == [10, 50, 150]


@pytest.mark.parametrize("suffix", [".nc", ".zarr"])
def test_cli_sweep_writes_a_readable_store(tmp_path, suffix):
    out = tmp_path / f"s{suffix}"
    args = ["sweep", "--vary", "sm.interval_s=20,40", "--model", "mems+sm", "--model", "mems", "--runs", "2", "--out", str(out), "--json"]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["dims"] == {"sm.interval_s": 2, "model": 2}
    ds = xr.open_dataset(out, engine="zarr" if suffix == ".zarr" else "h5netcdf")
    assert list(ds.model.values) == ["mems+sm", "mems"] and ds.attrs["runs"] == 2


@pytest.mark.parametrize(
    "vary", ["sm.interval_s=10:5:1", "sm.interval_s=1:10:0", "sm.interval_s=a:b:c", "nonsense.key=1,2", "sm.interval_s=0.15", "sm.interval_s"]
)
def test_cli_sweep_rejects_bad_grids(tmp_path, vary):
    result = runner.invoke(app, ["sweep", "--vary", vary, "--out", str(tmp_path / "x.nc")])
    assert result.exit_code == 2
    assert len(result.stderr.strip().splitlines()) == 1 and result.stderr.startswith("error:")


def test_cli_critical_json_contract():
    result = runner.invoke(app, ["critical", "time", "--vary", "imu.grade=150", "--vary", "sm.accuracy_m=50", "--interval-s", "20:240:20", "--runs", "3", "--json"])
    assert result.exit_code == 0, result.output
    rows = json.loads(result.stdout)["results"]
    assert {r["method"] for r in rows} == {"poly4", "direct"}
    for r in rows:
        assert {"imu.grade", "sm.accuracy_m", "method", "critical_time_s", "ci_low", "ci_high"} <= set(r)
        assert r["imu.grade"] == 150
    result = runner.invoke(app, ["critical", "accuracy", "--target-error-m", "30", "--vary", "sm.interval_s=10", "--set", "imu.grade=50", "--runs", "3", "--json"])
    assert result.exit_code == 0, result.output
    (row,) = json.loads(result.stdout)["results"]
    assert row["target_error_m"] == 30 and row["method"] == "direct"
    assert row["ci_low"] <= row["critical_accuracy_m"] <= row["ci_high"]


def test_cli_lincov_sweep_matches_monte_carlo(tmp_path):
    base = ["sweep", "--vary", "sm.interval_s=20,80", "--model", "mems+sm", "--model", "vn+mems+sm"]
    assert runner.invoke(app, [*base, "--engine", "lincov", "--out", str(tmp_path / "l.nc")]).exit_code == 0
    assert runner.invoke(app, [*base, "--runs", "100", "--out", str(tmp_path / "m.nc")]).exit_code == 0
    exact = xr.open_dataset(tmp_path / "l.nc", engine="h5netcdf")
    sampled = xr.open_dataset(tmp_path / "m.nc", engine="h5netcdf")
    assert exact.attrs["engine"] == "lincov" and float(exact.se_mean_error_m.max()) == 0.0
    # 100 runs: se ~0.3 %; the engines agree to well under 2 %
    np.testing.assert_allclose(exact.mean_error_m, sampled.mean_error_m, rtol=0.02)


def test_balanced_chunks_cover_the_runs_once_within_one_and_a_half_chunks():
    for start, stop, size in [(0, 30, 25), (0, 120, 25), (5, 6, 25), (0, 100, 25), (3, 40, 7), (0, 0, 25)]:
        chunks = sweep.balanced_chunks(start, stop, size)
        assert np.array_equal(np.concatenate(chunks or [np.arange(0)]), np.arange(start, stop))
        assert all(1 <= len(c) <= 1.5 * size for c in chunks)
    assert [len(c) for c in sweep.balanced_chunks(0, 30, 25)] == [30]  # not 25 + 5


def test_sweep_cells_do_not_depend_on_the_chunking(small, monkeypatch):
    grid = sweep.build_grid(small, {"sm.interval_s": [10, 40]}, ["mems+sm", "vn+mems+sm"])
    whole = sweep.run_sweep(grid)
    monkeypatch.setattr(sweep.mc, "chunk_size", lambda scenario: 2)  # 6 runs: 3 chunks
    xr.testing.assert_identical(sweep.run_sweep(grid), whole)
