"""The disk cache of truth trajectories: what it reads back is what it stored, and nothing
it meets on disk (damage, a file in place of its folder, an old code version) changes a result."""

import dataclasses

import numpy as np
import pytest

from navtrade import _disk_cache, trajectory
from navtrade.mechanization import MECHANIZATIONS


@pytest.fixture
def cache_dir(tmp_path, monkeypatch):
    monkeypatch.setenv(_disk_cache.CACHE_DIR_ENV, str(tmp_path / "cache"))
    trajectory.truth_at.cache.clear()  # the in-memory cache in front of it
    yield tmp_path / "cache"
    trajectory.truth_at.cache.clear()


def _flight(paper, mechanization="wgs84"):
    flight = paper.trajectory.model_copy(update={"phases": paper.trajectory.phases[:2]})
    return flight, paper.imu.rate_hz, mechanization


def _assert_same_truth(a, b):
    for field in dataclasses.fields(trajectory.Truth):
        x, y = getattr(a, field.name), getattr(b, field.name)
        if isinstance(x, np.ndarray):
            np.testing.assert_array_equal(x, y)
            assert x.dtype == y.dtype, field.name
        else:
            assert x == y and type(x) is type(y), field.name


def _entries(cache_dir):
    return sorted((cache_dir / "truth").glob("*.npz"))


def test_a_truth_read_back_is_the_computed_one(paper, cache_dir, monkeypatch):
    args = _flight(paper)
    computed = trajectory.generate(args[0], args[1], MECHANIZATIONS[args[2]])
    first = trajectory.truth_at(*args)
    assert len(_entries(cache_dir)) == 1
    trajectory.truth_at.cache.clear()
    monkeypatch.setattr(trajectory, "generate", lambda *a: pytest.fail("computed again instead of read"))
    read = trajectory.truth_at(*args)
    for truth in (first, read):
        _assert_same_truth(truth, computed)
    assert read.mechanization is MECHANIZATIONS["wgs84"] and read.position_geodetic is not None


def test_damaged_or_foreign_entries_are_computed_again(paper, cache_dir):
    args = _flight(paper, "kinematic")
    expected = trajectory.truth_at(*args)
    (entry,) = _entries(cache_dir)
    for damage in (entry.read_bytes()[: entry.stat().st_size // 2], b"not a zip", b""):
        entry.write_bytes(damage)
        trajectory.truth_at.cache.clear()
        _assert_same_truth(trajectory.truth_at(*args), expected)
        assert _entries(cache_dir) == [entry] and entry.stat().st_size > 1000  # written again, whole


def test_a_code_change_is_a_new_key(paper, cache_dir, monkeypatch):
    args = _flight(paper, "kinematic")
    trajectory.truth_at(*args)
    monkeypatch.setattr(_disk_cache, "_code_digest", lambda: "another version")
    trajectory.truth_at.cache.clear()
    trajectory.truth_at(*args)
    assert len(_entries(cache_dir)) == 2


@pytest.mark.parametrize("where", ["file", "off"])
def test_an_unusable_or_disabled_cache_changes_nothing(paper, tmp_path, monkeypatch, where):
    blocker = tmp_path / "a file"
    blocker.write_text("in the way")
    monkeypatch.setenv(_disk_cache.CACHE_DIR_ENV, str(blocker) if where == "file" else "")
    trajectory.truth_at.cache.clear()
    args = _flight(paper, "local-level")
    _assert_same_truth(trajectory.truth_at(*args), trajectory.generate(args[0], args[1], MECHANIZATIONS[args[2]]))
    assert blocker.read_text() == "in the way" and sorted(tmp_path.iterdir()) == [blocker]
    trajectory.truth_at.cache.clear()


def test_the_least_recently_used_entries_go_beyond_the_bound(paper, cache_dir, monkeypatch):
    monkeypatch.setattr(_disk_cache, "MAX_ENTRIES", 2)
    flights = [_flight(paper, name) for name in ("kinematic", "local-level", "wgs84")]
    for args in flights:
        trajectory.truth_at(*args)
    assert len(_entries(cache_dir)) == 2
    assert not list((cache_dir / "truth").glob("*.tmp"))
