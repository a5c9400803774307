"""Scenario loading, overrides and bad input."""

import json
import pickle

import pytest

import navtrade
from navtrade.config import ScenarioError, available_presets, parse_assignments, sm_overrides_from_eval, validate


def test_presets_load_and_paper_is_the_default():
    assert {"paper", "physical"} <= set(available_presets())
    paper = navtrade.load_scenario()
    assert paper.name == "paper" and len(paper.trajectory.phases) == 7
    assert paper.trajectory.duration_s == pytest.approx(1000.0)
    physical = navtrade.load_scenario(preset="physical")
    assert physical.ins.mechanization == "wgs84" and physical.fusion.model == "eskf"


def test_set_parses_toml_values_and_dotted_keys():
    values = parse_assignments(["sm.interval_s=50", "imu.bias_mode=random", "trajectory.initial_velocity_mps=[1,2,3]"])
    assert values == {"sm.interval_s": 50, "imu.bias_mode": "random", "trajectory.initial_velocity_mps": [1, 2, 3]}
    sc = navtrade.load_scenario(overrides=values | {"trajectory.phases.0.duration_s": 20.0})
    assert sc.sm.interval_s == 50 and sc.trajectory.phases[0].duration_s == 20.0


def test_file_merges_over_preset(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text("[sm]\naccuracy_m = 10.0\n")
    sc = navtrade.load_scenario(path)
    assert sc.sm.accuracy_m == 10.0 and sc.sm.interval_s == 100.0 and sc.name == "s"


@pytest.mark.parametrize(
    ("overrides", "fragment"),
    [
        ({"imu.nonsense": 1}, "imu.nonsense: unknown key"),
        ({"imu.grade": "high"}, "imu.grade = 'high'"),
        ({"sm.interval_s": -5}, "sm.interval_s = -5"),
        ({"sm.interval_s": 0}, "sm.interval_s = 0"),
        ({"sm.interval_s": 0.25}, "multiple of trajectory.step_s"),
        ({"vo.period_s": float("nan")}, "vo.period_s = nan"),
        ({"trajectory.phases": []}, "trajectory.phases"),
        ({"imu.rate_hz": 15}, "imu.rate_hz = 15"),
        ({"imu.preset": "unobtainium"}, "imu.preset = 'unobtainium'"),
        ({"trajectory.phases.9.duration_s": 1}, "list index"),
    ],
)
def test_bad_values_name_the_key_and_value(overrides, fragment):
    with pytest.raises(ScenarioError) as err:
        navtrade.load_scenario(overrides=overrides)
    message = str(err.value)
    assert fragment in message and "\n" not in message


def test_malformed_toml_and_missing_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[sm\naccuracy_m = ")
    with pytest.raises(ScenarioError, match="invalid TOML"):
        navtrade.load_scenario(bad)
    with pytest.raises(ScenarioError, match="cannot be read"):
        navtrade.load_scenario(tmp_path / "absent.toml")


def test_sm_from_eval_sets_accuracy_outliers_and_interval(tmp_path):
    (tmp_path / "eval.json").write_text(
        json.dumps({"sm_model": {"accuracy_m": 12.0, "accuracy_x_m": 11, "accuracy_y_m": 13, "outlier_probability": 0.05, "latency_s": 0.23, "distribution": "gaussian"}})
    )
    assert sm_overrides_from_eval(tmp_path, 0.1)["sm.interval_s"] == pytest.approx(0.3)
    sc = navtrade.load_scenario(sm_from=tmp_path / "eval.json")
    assert (sc.sm.accuracy_m, sc.sm.outlier_probability, sc.sm.distribution) == (12.0, 0.05, "gaussian")
    with pytest.raises(ScenarioError, match="missing.json: cannot be read"):
        navtrade.load_scenario(sm_from=tmp_path / "missing.json")
    (tmp_path / "other.json").write_text(json.dumps({"results": []}))
    with pytest.raises(ScenarioError, match="sm_model"):
        navtrade.load_scenario(sm_from=tmp_path / "other.json")


@pytest.mark.parametrize(
    ("old", "new"),
    [
        ("imu.gyro_walk_dph", "imu.gyro_uniform_white_dph"),
        ("imu.accel_walk_ug", "imu.accel_uniform_white_ug"),
        ("imu.grade_unit_gyro_walk_dph", "imu.grade_unit_gyro_uniform_white_dph"),
        ("imu.grade_unit_accel_walk_ug", "imu.grade_unit_accel_uniform_white_ug"),
    ],
)
def test_renamed_walk_keys_point_to_their_new_name(old, new):
    with pytest.raises(ScenarioError) as err:
        navtrade.load_scenario(overrides={old: 1.0})
    message = str(err.value)
    assert "\n" not in message and message.startswith(f"{old}: renamed to {new} ")
    assert getattr(navtrade.load_scenario(overrides={new: 1.0}).imu, new.removeprefix("imu.")) == 1.0


def _navtrade_imports(module: str) -> set[str]:
    """navtrade modules a module imports anywhere in its source (function-level too)."""
    import ast
    import importlib.util

    tree = ast.parse(open(importlib.util.find_spec(module).origin).read())
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("navtrade"):
            found.add(node.module)
            found.update(f"{node.module}.{a.name}" for a in node.names if importlib.util.find_spec(node.module).submodule_search_locations)
        elif isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.startswith("navtrade"))
    # the top-level package (the public facade importing config) is not a dependency of its submodules
    return {m for m in found if m != "navtrade" and importlib.util.find_spec(m) is not None}


def test_config_does_not_import_back_from_what_it_imports():
    # config <-> sensors.imu was a cycle (issue 14): nothing config reaches may reach config
    seen, todo = set(), list(_navtrade_imports("navtrade.config"))
    while todo:
        module = todo.pop()
        if module not in seen:
            seen.add(module)
            todo.extend(_navtrade_imports(module))
    assert "navtrade.config" not in seen
    assert "navtrade.sensors.datasheets" in seen


def test_hash_is_kept_per_instance_and_equality_compares_fields():
    """The hash is computed once per instance (kept beside the fields): equality and the hash
    follow the fields whether or not either side was hashed, a copy with updates and an
    override hash afresh, and a pickle carries no hash (string hashes differ between processes)."""
    a, b = navtrade.load_scenario(), navtrade.load_scenario()
    assert a == b and b == a  # neither hashed
    assert hash(a) == hash(b) and a == b
    c = navtrade.load_scenario()
    assert a == c and c == a and a.model_dump() == c.model_dump() and dict(a) == dict(c)  # one hashed
    other = a.with_overrides({"sm.accuracy_m": a.sm.accuracy_m + 1.0})
    assert other != a and hash(other.sm) != hash(a.sm) and other.sm is not a.sm
    renamed = a.model_copy(update={"name": "renamed"})
    assert renamed != a and hash(renamed) == hash(a.model_copy(update={"name": "renamed"}))
    assert hash(renamed) != hash(a)
    restored = pickle.loads(pickle.dumps(a))
    assert "_hash" not in restored.__dict__ and restored == a and hash(restored) == hash(a)
    assert {a: 1}[restored] == 1 and {a.trajectory: 1}[restored.trajectory] == 1


def test_an_override_keeps_the_sections_it_leaves_equal_as_they_are():
    """with_overrides shares the sections it did not change (frozen: sharing is safe), so the
    caches keyed on them match by identity; the result equals the scenario validated afresh."""
    base = navtrade.load_scenario()
    changed = base.with_overrides({"sm.interval_s": 50.0, "montecarlo.runs": 7})
    fresh = validate({**base.to_dict(), "sm": {**base.sm.model_dump(), "interval_s": 50.0},
                                      "montecarlo": {**base.montecarlo.model_dump(), "runs": 7}})
    assert changed == fresh and hash(changed) == hash(fresh)
    assert changed.sm is not base.sm and changed.montecarlo is not base.montecarlo
    for name in ("trajectory", "imu", "vo", "baro", "camera", "map", "fusion", "ins"):
        assert getattr(changed, name) is getattr(base, name), name
    # an override to the value it had changes nothing, and keeps everything
    same = base.with_overrides({"sm.interval_s": base.sm.interval_s})
    assert same == base and all(getattr(same, name) is getattr(base, name) for name in type(base).model_fields)
