"""The caches never serve a result computed for other settings.

Every scenario key is changed one at a time (found by walking the pydantic model,
nested tables and list items included, so keys added later are covered without
editing this file); each engine's result for the changed scenario, computed with
the caches warm from the base scenario (and the keys changed before it), must equal
the same result computed with every cache empty.
"""

import re
import typing

import numpy as np
import pytest
from pydantic import BaseModel

import navtrade
from navtrade.analysis import lincov
from navtrade.config import FUSION_MODELS, LINEAR_MODELS, ScenarioError
from navtrade.experiments import montecarlo as mc
from navtrade.fusion import eskf
from navtrade.sensors.datasheets import IMU_PRESETS

# short flight with a turn and a climb, noisy IMU and random biases: every input matters
BASE = {
    "trajectory.phases": [
        {"duration_s": 4.0, "body_rate_dps": [0.0, 0.0, 3.0]},
        {"duration_s": 4.0, "accel_mps2": [0.5, 0.0, -0.2]},
    ],
    "imu.bias_mode": "random",
    "imu.grade_unit_gyro_arw_dpsh": 0.01,
    "imu.gyro_bias_correlation_s": 100.0,  # so that each bias instability can be set alone
    "imu.accel_bias_correlation_s": 100.0,
    "vo.period_s": 1.0,
    "sm.interval_s": 2.0,
    "sm.outlier_probability": 0.1,
    "montecarlo.runs": 3,
    # not the VO cascade: it refuses vo.enabled = false, so that key could not be changed
    # (each engine's model is set in _results)
    "fusion.model": "mems+sm",
}


def _leaves(model: BaseModel, prefix: str = ""):
    """(dotted key, value, annotation) of every scalar key of a model, nested ones included."""
    for name, field in type(model).model_fields.items():
        value, key = getattr(model, name), prefix + name
        if isinstance(value, BaseModel):
            yield from _leaves(value, key + ".")
        elif isinstance(value, list):
            for i, item in enumerate(value):
                if isinstance(item, BaseModel):
                    yield from _leaves(item, f"{key}.{i}.")
                else:
                    yield f"{key}.{i}", item, None
        else:
            yield key, value, field.annotation


def _literals(annotation) -> list:
    if typing.get_origin(annotation) is typing.Literal:
        return list(typing.get_args(annotation))
    return [v for arg in typing.get_args(annotation) for v in _literals(arg)]


def _candidates(value, annotation) -> list:
    """Other values to try for a key, most telling first (the first valid one is used)."""
    other = [v for v in _literals(annotation) if v != value]
    if isinstance(value, bool):
        return [not value]
    if isinstance(value, (int, float)):
        return other + ([value * 2, value / 2, value + 1] if value else [1, 0.5])
    return other + [1.0, 0.5, f"{value}-changed", *IMU_PRESETS]


def _changed(base, key, value, annotation):
    """The scenario with ``key`` changed to its first valid candidate, or None."""
    for candidate in _candidates(value, annotation):
        try:
            return base.with_overrides({key: candidate})
        except ScenarioError:
            continue
    return None


ENGINES = [("mc", m) for m in FUSION_MODELS if m != "mems"] + [("lincov", m) for m in LINEAR_MODELS if m != "mems"]
"""``mems`` is left out: its cached inputs (truth, free INS, draws; lincov's INS rows) are
those of ``mems+sm``, which reads them all."""


def _results(scenario) -> dict:
    """Every engine's result for the scenario (arrays, or the refusal message)."""
    out = {}
    runs = np.arange(scenario.montecarlo.runs)
    for engine, model in ENGINES:
        try:
            one = scenario.with_overrides({"fusion.model": model})
            if engine == "mc":
                out[engine, model] = mc.position_errors(one, runs)
            else:
                mom = lincov.moments(one)
                out[engine, model] = (mom.mean_n, mom.cov_n, mom.rows)
        except ScenarioError as err:
            out[engine, model] = str(err)
    return out


def _same(a, b) -> bool:
    if isinstance(a, str) or isinstance(b, str):
        return a == b
    if isinstance(a, tuple):
        return all(_same(x, y) for x, y in zip(a, b, strict=True))
    return a.shape == b.shape and np.array_equal(a, b, equal_nan=True)


# a flight is all body-rate phases or all path phases: keys of the other kind are changed on this one
PATH_PHASES = [
    {"duration_s": 4.0, "turn_rate_dps": 3.0, "roll_rate_dps": 10.0},
    {"duration_s": 4.0, "climb_angle_deg": 2.0, "speed_rate_mps2": 0.5, "pitch_rate_dps": 5.0},
    {"duration_s": 4.0, "vertical_speed_mps": 1.0},
]
BASES = (navtrade.load_scenario(overrides=BASE),
         navtrade.load_scenario(overrides=BASE | {"trajectory.phases": PATH_PHASES}))
NOT_RUN = {"sm.source", "map.image_band", "trajectory.waypoints", "trajectory.waypoint_file", "trajectory.source"}
"""``sm.source = "images"`` renders a camera view per fix (vision extra, a map): the flight,
INS and filter caches it reads are the ones covered here, its map cache is keyed on the
file's path and modification time. A mission plan (``waypoints``, ``waypoint_file``) needs
a list of tables or a file, which the candidates do not build yet (as do a recorded
``trajectory.source`` and a map's ``image_band``); they are fields of the
Trajectory every flight cache is keyed on (not yet exercised here)."""


def _cases() -> tuple[list, set]:
    """(base, key, changed scenario) for every key (a list item's field once), and the keys
    no base could change."""
    cases, covered, seen = [], set(), set()
    for base in BASES:
        for key, value, annotation in _leaves(base):
            field = re.sub(r"\.\d+\.", ".N.", key)  # one item of a list of tables stands for all
            seen.add(field)
            if field in covered or field in NOT_RUN:
                continue
            changed = _changed(base, key, value, annotation)
            if changed is not None:
                covered.add(field)
                cases.append((base, key, changed))
    return cases, seen - covered - NOT_RUN


CASES, UNCHANGEABLE = _cases()


def test_the_walk_finds_nested_and_list_keys():
    keys = {key for _, key, _ in CASES}
    assert {"trajectory.phases.0.accel_mps2.2", "trajectory.initial_position_m.0"} <= keys
    assert {"vo.error_m", "vo.enabled", "baro.noise_m", "sm.phase", "fusion.sm_gate_sigma", "ins.mechanization"} <= keys
    assert {"montecarlo.seed", "montecarlo.runs", "imu.preset", "trajectory.phases.0.turn_rate_dps"} <= keys
    assert not UNCHANGEABLE, f"no valid other value for {sorted(UNCHANGEABLE)}: extend _candidates or BASES"


def test_changing_a_key_recomputes_every_cached_result():
    wrong = []
    for base in BASES:
        mine = [(key, changed) for b, key, changed in CASES if b is base]
        navtrade.clear_caches()
        _results(base)  # warm every cache with the base scenario ...
        warm = {key: _results(changed) for key, changed in mine}  # ... and with each key before
        for key, changed in mine:
            navtrade.clear_caches()
            cold = _results(changed)
            wrong += [f"{key}: {what}" for what in cold if not _same(warm[key][what], cold[what])]
    assert not wrong, f"served from a cache of other settings: {wrong}"


def test_the_eskf_gains_read_no_montecarlo_key():
    """``eskf.schedule`` is keyed on the scenario without its montecarlo table: check that the
    covariance pass (uncached) does not read it."""
    base = BASES[0].with_overrides({"fusion.model": "eskf"})
    truth = mc.truth_of(base)
    reference = eskf.covariance_pass(base, truth)
    for key, value, annotation in _leaves(base.montecarlo, "montecarlo."):
        other = eskf.covariance_pass(_changed(base, key, value, annotation), truth)
        for field in ("K_vo", "K_sm", "S_sm", "sigma", "P_position"):
            assert np.array_equal(getattr(other, field), getattr(reference, field)), f"{key}: {field}"


def test_a_raised_total_budget_keeps_more_and_evicts_back_after_the_block():
    from navtrade import _cache

    @_cache.cached(per_run=True)
    def block(index: int) -> np.ndarray:
        return np.zeros(_cache.TOTAL_MAX_BYTES // 16)  # 1/2 of the default budget each

    try:
        with _cache.total_budget(4 * _cache.TOTAL_MAX_BYTES):
            for i in range(3):
                block(i)
            assert len(block.cache._items) == 3  # 1.5 default budgets: kept under the raised one
        assert len(block.cache._items) == 1  # back under the default: the newest alone
        block(3)
        assert len(block.cache._items) == 1
    finally:
        _cache._CACHES.remove(block.cache)


def test_a_call_by_position_has_the_key_of_the_same_call_bound():
    """A key of arguments all given by position skips binding: it must be the bound key,
    so ``f(a, b)``, ``f(a, b=b)`` and ``f(a)`` with b's default are one entry."""
    from navtrade import _cache

    @_cache.cached()
    def scaled(values, factor=2.0):
        return values * factor

    try:
        runs = np.arange(3)
        assert scaled.key(runs, 2.0) == scaled.key(runs, factor=2.0) == scaled.key(runs) == scaled.key(values=runs)
        assert scaled.key(runs, 3.0) != scaled.key(runs)
        scaled(runs, 2.0)
        scaled(runs)
        scaled(values=runs, factor=2.0)
        assert scaled.cache.misses == 1 and scaled.cache.hits == 2
    finally:
        _cache._CACHES.remove(scaled.cache)
