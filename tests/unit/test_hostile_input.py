"""Hostile input: the scenario loader and the --set / --vary parsers.

Every input gets a correct result or a one-line ScenarioError: never another
exception, a hang or a silently wrong grid.
"""

import math
import os
import subprocess
import sys
import time

import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from navtrade.config import ScenarioError, load_scenario, parse_assignments  # noqa: E402
from navtrade.experiments import plan  # noqa: E402
from navtrade.experiments.sweep import MAX_GRID_CELLS, MAX_GRID_VALUES, build_grid, parse_spec, parse_vary  # noqa: E402

SETTINGS = settings(max_examples=int(os.environ.get("NAVTRADE_HYPOTHESIS_EXAMPLES", 60)), deadline=None, suppress_health_check=[HealthCheck.too_slow])

KEYS = [
    "imu.grade", "imu.rate_hz", "imu.bias_mode", "imu.preset", "sm.interval_s", "sm.accuracy_m",
    "sm.distribution", "sm.outlier_probability", "vo.period_s", "vo.error_m", "trajectory.step_s",
    "trajectory.phases", "trajectory.phases.0.duration_s", "trajectory.phases.0.body_rate_dps",
    "trajectory.phases.9", "trajectory.initial_velocity_mps", "montecarlo.runs", "montecarlo.seed",
    "fusion.model", "fusion.sm_gate_sigma", "ins.mechanization", "name", "name.x", "imu.grade.x",
    "unknown", "imu.unknown", "", ".", "a..b", "trajectory.phases.-1", "trajectory.phases.\u00b2",
    "trajectory.phases.\u0663.duration_s", "montecarlo", "imu",
]
NUMBERS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(10**30), max_value=10**30),
    st.sampled_from([0, -1, 1e-300, 1e300, 1e308, -0.0, 2**63, 2**64, 10**400]),
)
VALUES = st.recursive(
    st.one_of(NUMBERS, st.booleans(), st.text(max_size=8), st.none()),
    lambda inner: st.one_of(st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=5), inner, max_size=3)),
    max_leaves=6,
)


def _finite_scenario_ok(scenario) -> None:
    """A scenario that loads has sane, finite numbers (a correct result)."""
    data = scenario.to_dict()

    def walk(node):
        if isinstance(node, dict):
            for v in node.values():
                walk(v)
        elif isinstance(node, list):
            for v in node:
                walk(v)
        elif isinstance(node, float):
            assert math.isfinite(node)

    walk(data)
    samples = scenario.trajectory.duration_s / scenario.trajectory.step_s
    assert samples <= 1e8
    assert 0 <= scenario.montecarlo.seed < 2**63
    scenario.model_dump_json()  # what a sweep stores must serialize


def _loads_or_refuses_in_one_line(overrides) -> None:
    """A scenario either loads and is finite, or is refused with a one-line error."""
    try:
        scenario = load_scenario(overrides=overrides)
    except ScenarioError as err:
        assert "\n" not in str(err)
        return
    _finite_scenario_ok(scenario)


@SETTINGS
@given(st.dictionaries(st.sampled_from(KEYS), VALUES, max_size=3))
def test_load_scenario_random_overrides(overrides):
    _loads_or_refuses_in_one_line(overrides)


@pytest.mark.parametrize("key", ["\n", "a\rb", "\x1b[31m"])
def test_a_key_with_control_characters_is_refused_in_one_line_naming_it(key):
    # hypothesis found {"montecarlo": {"\n": None}} printing the key's line break verbatim
    with pytest.raises(ScenarioError) as err:
        load_scenario(overrides={"montecarlo": {key: None}})
    assert "\n" not in str(err.value) and "\r" not in str(err.value) and "\x1b" not in str(err.value)
    assert str(err.value).startswith(f"montecarlo.{key!r}: unknown key")


@SETTINGS
@given(st.lists(st.text(max_size=30), max_size=4))
def test_parse_assignments_random_text(items):
    try:
        overrides = parse_assignments(items)
    except ScenarioError as err:
        assert "\n" not in str(err)
        return
    _loads_or_refuses_in_one_line(overrides)


@SETTINGS
@given(st.sampled_from(KEYS), st.sampled_from(["nan", "inf", "-inf", "1e400", "-1", "0", "1e308", "1e-320", "true", "[1,2,3]",
                                               "{a=1}", "'x'", "\"\"", "[", "1__0", "0x10", "1979-05-27", "9" * 400]))
def test_set_adversarial_values(key, text):
    try:
        scenario = load_scenario(overrides=parse_assignments([f"{key}={text}"]))
    except ScenarioError as err:
        assert "\n" not in str(err)
        return
    _finite_scenario_ok(scenario)


TOML_PIECES = st.sampled_from([
    "[imu]\n", "grade = ", "1e400", "nan", "inf", "-5", "\"x\"", "[[trajectory.phases]]\n", "duration_s = ",
    "[sm]\n", "interval_s = ", "1e-300", "0.1", "\n", "=", "[", "]", "{", "}", "'''", "\\u0000", "[trajectory]\n",
    "step_s = ", "1e300", "[montecarlo]\n", "runs = ", "99999999999999999999", "foo = 1\n", "\xff", "a.b.c.d = 1\n",
])


@SETTINGS
@given(st.one_of(st.text(max_size=60), st.lists(TOML_PIECES, max_size=12).map("".join)))
def test_load_scenario_random_toml(tmp_path_factory, text):
    path = tmp_path_factory.mktemp("toml") / "scenario.toml"
    path.write_text(text, encoding="utf-8", errors="surrogatepass")
    try:
        scenario = load_scenario(path)
    except ScenarioError as err:
        assert "\n" not in str(err)
        return
    _finite_scenario_ok(scenario)


def test_load_scenario_binary_and_deep_files(tmp_path):
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b"\xff\xfe[imu]\ngrade = 1\n")
    with pytest.raises(ScenarioError, match="binary.toml"):
        load_scenario(binary)
    deep = tmp_path / "deep.toml"
    deep.write_text("x" + ".x" * 3000 + " = 1\n")
    with pytest.raises(ScenarioError):
        load_scenario(deep)
    with pytest.raises(ScenarioError):
        load_scenario(tmp_path)  # a folder


@pytest.mark.parametrize("override", [
    {"trajectory.step_s": 1e-300},
    {"trajectory.phases": [{"duration_s": 1e300}]},
    {"trajectory.phases.0.duration_s": 1e308, "trajectory.step_s": 1e-300},
    {"sm.interval_s": 1e300},
    {"vo.period_s": 1e300},
    {"imu.rate_hz": 1e-300},
    {"montecarlo.seed": 10**400},
    {"montecarlo.runs": 10**400},
])
def test_absurd_durations_refused_quickly(override):
    start = time.perf_counter()
    with pytest.raises(ScenarioError):
        load_scenario(overrides=override)
    assert time.perf_counter() - start < 1.0


RANGE_NUMBERS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.integers(min_value=-(10**6), max_value=10**6),
    st.sampled_from(["nan", "inf", "-inf", "", "x", "1e400", "0", "-0", "1e-300", "1e308"]),
)


@SETTINGS
@given(RANGE_NUMBERS, RANGE_NUMBERS, RANGE_NUMBERS)
def test_parse_spec_random_ranges(start, stop, step):
    spec = f"{start}:{stop}:{step}"
    t0 = time.perf_counter()
    try:
        values = parse_spec("sm.interval_s", spec)
    except ScenarioError as err:
        assert "\n" not in str(err)
        return
    assert time.perf_counter() - t0 < 2.0
    a, b, s = float(start), float(stop), float(step)
    assert all(math.isfinite(v) for v in (a, b, s)) and s > 0 and b >= a
    assert 1 <= len(values) <= MAX_GRID_VALUES
    assert len(set(values)) == len(values), "a range must not repeat values"
    assert values == sorted(values)
    assert math.isclose(values[0], a, rel_tol=1e-9, abs_tol=1e-12)
    assert values[-1] <= b + abs(s) * 1e-6
    assert b - values[-1] < s * (1 + 1e-6)  # no value of the range is lost


@pytest.mark.parametrize("spec", ["1:2:0", "1:2:-1", "2:1:1", "0:1e308:1e-308", "0:1:1e-300", "1:2", "1:2:3:4",
                                  "nan:1:1", "0:inf:1", "a:b:c", "", " ", "1e15:1.0000000000001e15:0.01",
                                  "10,10", "1,1.0", "1:1e300:1e295", "9" * 400 + "," + "9" * 400])
def test_parse_spec_refuses(spec):
    with pytest.raises(ScenarioError):
        parse_spec("sm.interval_s", spec)


def test_parse_spec_ranges_are_exact():
    assert parse_spec("k", "10:200:10") == list(range(10, 201, 10))
    assert parse_spec("k", "0:0.3:0.1") == [0.0, 0.1, 0.2, 0.3]
    assert parse_spec("k", "5:5:1") == [5]
    assert parse_spec("k", "-3:-1:1") == [-3, -2, -1]
    assert parse_spec("k", "1e-13:5e-13:1e-13") == [1e-13, 2e-13, 3e-13, 4e-13, 5e-13]
    assert parse_spec("k", "-0.3:0.3:0.1") == [-0.3, -0.2, -0.1, 0.0, 0.1, 0.2, 0.3]
    assert len(parse_spec("k", "0:1e-12:1e-13")) == 11


@SETTINGS
@given(st.lists(st.text(max_size=25), max_size=3))
def test_parse_vary_random_text(items):
    try:
        axes = parse_vary(items)
    except ScenarioError as err:
        assert "\n" not in str(err)
        return
    assert len(axes) == len(items)
    for values in axes.values():
        assert 1 <= len(values) <= MAX_GRID_VALUES


@SETTINGS
@given(st.lists(st.sampled_from(KEYS[:20]), min_size=1, max_size=2, unique=True),
       st.lists(st.sampled_from(["1", "0", "-1", "nan", "1e300", "x", "true", "0.05", "150", "1:3:1"]), min_size=1, max_size=3))
def test_build_grid_random_axes(paper, keys, specs):
    try:
        axes = parse_vary([f"{k}={','.join(specs) if ':' not in specs[0] else specs[0]}" for k in keys])
        grid = build_grid(paper, axes, ["mems+sm"])
    except ScenarioError as err:
        assert "\n" not in str(err)
        return
    assert len(grid.cells) == math.prod(len(v) for v in axes.values())
    for cell in grid.cells:  # every cell holds exactly its coordinates
        for key, i in zip(axes, cell.index):
            node = cell.scenario.to_dict()
            for part in key.split("."):
                node = node[int(part)] if isinstance(node, list) else node[part]
            assert node == axes[key][i] or node == pytest.approx(axes[key][i])


def test_undecodable_command_line_bytes_refused():
    with pytest.raises(ScenarioError, match="UTF-8"):
        parse_assignments(["name=\udcff"])
    with pytest.raises(ScenarioError, match="UTF-8"):
        parse_vary(["name=a,\udcff"])


def test_millions_of_cells_refused_fast(paper):
    axes = parse_vary(["imu.grade=1:1000:1", "sm.accuracy_m=1:1000:1", "sm.interval_s=10,20"])
    start = time.perf_counter()
    with pytest.raises(ScenarioError, match="cells"):
        build_grid(paper, axes, ["mems+sm"])
    assert time.perf_counter() - start < 1.0
    assert plan.grid_cells(axes, ["mems+sm"]) == 2_000_000 > MAX_GRID_CELLS


def _cli(*args, timeout=60):
    return subprocess.run([sys.executable, "-m", "navtrade", *args], capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize("vary", ["sm.interval_s=1:2:0", "sm.interval_s", "nope.key=1,2", "sm.interval_s=nan,1",
                                  "imu.grade=1:1000000:1", "fusion.model=mems"])
def test_cli_bad_vary_exits_2_one_line(tmp_path, vary):
    result = _cli("sweep", "--vary", vary, "--runs", "2", "--out", str(tmp_path / "x.nc"))
    assert result.returncode == 2, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:"), result.stderr
    assert "Traceback" not in result.stderr


def test_cli_expensive_grid_asks_for_yes(tmp_path):
    result = _cli("sweep", "--vary", "sm.interval_s=10:400:10", "--model", "vn+mems+sm", "--runs", "1000000",
                  "--out", str(tmp_path / "x.nc"))
    assert result.returncode == 2
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "--yes" in lines[0] and "min" in lines[0], result.stderr
    many = _cli("sweep", "--vary", "imu.grade=1:500:1", "--vary", "sm.accuracy_m=1:500:1", "--runs", "1",
                "--out", str(tmp_path / "x.nc"))
    assert many.returncode == 2 and "--yes" in many.stderr and "250000 cells" in many.stderr, many.stderr
