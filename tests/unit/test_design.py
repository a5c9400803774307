"""`navtrade design` on a small catalog: brute force, Pareto dominance, lincov against Monte Carlo."""

import itertools
import subprocess
import sys

import pytest

from navtrade.analysis import design
from navtrade.analysis.critical import metrics_of
from navtrade.config import load_scenario

RUNS = 30
TARGET_M = 40.0
CATALOG = f"""
[design]
runs = {RUNS}
sm_interval_s = [20, 60]

[[imu]]
name = "paper k=150"
cost = 100
grade = 150.0

[[imu]]
name = "BMI088"
cost = 15
preset = "consumer-mems"

[[matcher]]
name = "m20"
cost = 0
accuracy_m = 20.0

[[matcher]]
name = "m5"
cost = 50
cost_per_fix_hz = 600
accuracy_m = 5.0

[[vo]]
name = "off"
cost = 0
enabled = false

[[vo]]
name = "on"
cost = 150
enabled = true

[[fusion]]
model = "mems+sm"

[[fusion]]
model = "vn+mems+sm"
"""
IMUS = {"paper k=150": ({"imu.grade": 150.0}, 100.0), "BMI088": ({"imu.preset": "consumer-mems"}, 15.0)}
MATCHERS = {"m20": (20.0, 0.0, 0.0), "m5": (5.0, 50.0, 600.0)}  # accuracy m, cost, cost per fix/s
OPTIONS = {"mems+sm": ("off", 0.0), "vn+mems+sm": ("on", 150.0)}  # the VO each model goes with


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    path = tmp_path_factory.mktemp("design") / "catalog.toml"
    path.write_text(CATALOG)
    return design.run_design(design.load_catalog(path), path.parent, TARGET_M)


def _brute_force() -> list[dict]:
    """Every combination evaluated on its own, with the costs added by hand."""
    rows = []
    for (imu, (keys, imu_cost)), (matcher, (acc, m_cost, per_hz)), (model, (vo, vo_cost)), t in itertools.product(
        IMUS.items(), MATCHERS.items(), OPTIONS.items(), (20.0, 60.0)
    ):
        sc = load_scenario(overrides=keys | {"sm.accuracy_m": acc, "fusion.model": model, "sm.interval_s": t,
                                             "montecarlo.runs": RUNS})
        exact = "imu.grade" in keys  # the paper terms: lincov is exact; the datasheet preset needs Monte Carlo
        error = metrics_of(sc, "lincov" if exact else "mc")["mean_error_m"]
        rows.append({"imu": imu, "matcher": matcher, "vo": vo, "model": model, "sm_interval_s": t,
                     "cost": imu_cost + m_cost + per_hz / t + vo_cost, "error_m": error})
    return rows


def test_cheapest_feasible_design_is_the_brute_force_one(result):
    rows = _brute_force()
    assert result["combinations"] == len(rows) == 16
    best = min((r for r in rows if r["error_m"] <= TARGET_M), key=lambda r: (r["cost"], r["error_m"]))
    cheapest = result["cheapest"]
    assert {k: cheapest[k] for k in best if k != "error_m"} == {k: best[k] for k in best if k != "error_m"}
    assert cheapest["error_m"] == pytest.approx(best["error_m"], rel=1e-9)  # same engine, same numbers
    assert result["feasible"] == sum(r["error_m"] <= TARGET_M for r in rows)
    assert result["lincov_screened"] == 8 and result["mc_screened"] == 8


def test_pareto_front_is_exactly_the_non_dominated_set(result):
    def dominates(a, b):
        return a["cost"] <= b["cost"] and a["error_m"] <= b["error_m"] and (a["cost"], a["error_m"]) != (b["cost"], b["error_m"])

    rows = result["rows"]
    front = result["pareto"]
    assert front and all(not any(dominates(r, f) for r in rows) for f in front)
    assert all(any(dominates(f, r) for f in front) for r in rows if not r["pareto"])
    assert [f["cost"] for f in front] == sorted(f["cost"] for f in front)


def test_lincov_screening_agrees_with_monte_carlo_confirmation(result):
    confirmed = [r for r in result["rows"] if r["screen_engine"] == "lincov" and "mc_error_m" in r]
    assert confirmed, "the front and the feasible rows are confirmed by Monte Carlo"
    for r in confirmed:
        se = (r["mc_high_m"] - r["mc_low_m"]) / (2 * 1.959964)
        # 3 standard errors of a 30-run mean: a correct lincov falls outside with probability 0.3 %
        assert abs(r["error_m"] - r["mc_error_m"]) <= 3 * se, r


def test_longest_interval_is_the_first_crossing_of_each_feasible_pair(result):
    rows = {(r["imu"], r["matcher"], r["model"]): r for r in result["longest_interval"]}
    row = rows["paper k=150", "m20", "mems+sm"]  # 20 s meets 40 m, 60 s does not (see the brute force)
    assert row["status"] == "crossing" and 20.0 <= row["longest_interval_s"] < 60.0
    sc = load_scenario(overrides={"sm.accuracy_m": 20.0, "fusion.model": "mems+sm"})
    at = lambda t: metrics_of(sc.with_overrides({"sm.interval_s": t}), "lincov")["mean_error_m"]  # noqa: E731
    assert at(row["longest_interval_s"]) <= TARGET_M < at(round(row["longest_interval_s"] + 0.1, 9))


@pytest.mark.parametrize("bad, says", [
    ('cost = true', "imu.0.cost = True"),
    ('cost = 1\ngyro_bias_dh = 1.0', "unknown key"),
])
def test_bad_catalogs_are_refused_in_one_line(tmp_path, bad, says):
    text = CATALOG.replace("cost = 100\ngrade = 150.0", bad + "\ngrade = 150.0", 1)
    path = tmp_path / "bad.toml"
    path.write_text(text)
    out = subprocess.run([sys.executable, "-m", "navtrade", "design", str(path), "--target-error-m", "40"],
                         capture_output=True, text=True)
    assert out.returncode == 2 and says in out.stderr and "Traceback" not in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1


def test_example_catalog_is_valid_and_cites_its_datasheets():
    from pathlib import Path

    path = Path(__file__).parents[2] / "examples" / "design_catalog.toml"
    catalog = design.load_catalog(path)
    combos = design.combinations(catalog, path.parent)  # every scenario validated
    imus = {c.imu for c in combos}
    assert {"BMI088", "ADIS16470", "ADIS16490", "STIM300"} <= imus
    assert all(entry.source for entry in catalog.imu)
    # 7 IMUs x 3 matchers x 4 (model, VO) pairings (mems+sm and eskf without VO, vn+mems+sm
    # and eskf with it) x 7 intervals, none below a matcher's latency
    assert len(combos) == 7 * 3 * 4 * 7
    assert {c.scenario.vo.enabled for c in combos if c.model == "eskf"} == {True, False}
    assert all(c.scenario.vo.enabled == (c.vo != "off") for c in combos)


def test_the_front_figure_skips_a_monte_carlo_interval_with_an_open_end():
    import matplotlib

    matplotlib.use("Agg")
    from navtrade import plots

    rows = [{"cost": 1.0, "error_m": 20.0, "feasible": True}]
    front = [{"cost": 1.0, "error_m": 20.0, "mc_error_m": 21.0, "mc_low_m": 18.0, "mc_high_m": None}]  # p95, few runs
    fig = plots.design_front({"rows": rows, "pareto": front, "target_error_m": 30.0, "metric": "p95",
                              "combinations": 1, "runs": 4, "seed": 1})
    assert fig.axes[0].get_ylabel().endswith("[m]")  # drawn, no TypeError on the open end


# one IMU, one matcher, VO off and on, mems+sm and the ESKF (4 runs: the ESKF's passes dominate)
ESKF_CATALOG = (CATALOG.replace(f"runs = {RUNS}", "runs = 4")
                .replace('[[imu]]\nname = "BMI088"\ncost = 15\npreset = "consumer-mems"\n\n', "")
                .replace('[[matcher]]\nname = "m5"\ncost = 50\ncost_per_fix_hz = 600\naccuracy_m = 5.0\n\n', "")
                .replace('model = "vn+mems+sm"', 'model = "eskf"'))


def test_worker_processes_give_the_same_answer_to_the_bit(tmp_path):
    path = tmp_path / "catalog.toml"
    path.write_text(ESKF_CATALOG)
    catalog = design.load_catalog(path)
    serial, pooled = (design.run_design(catalog, tmp_path, TARGET_M, workers=w) for w in (1, 2))
    for result in (serial, pooled):
        result.pop("timing_s")
    assert serial == pooled  # every row, the front and each bisection: floats compared exactly
    assert {r["model"] for r in serial["rows"]} == {"mems+sm", "eskf"} and serial["combinations"] == 6
    for r in serial["rows"]:  # each combination is the one evaluated on its own
        if r["model"] == "eskf":
            sc = load_scenario(overrides={"imu.grade": 150.0, "sm.accuracy_m": 20.0, "fusion.model": "eskf",
                                          "vo.enabled": r["vo"] == "on", "sm.interval_s": r["sm_interval_s"],
                                          "montecarlo.runs": 4})
            assert r["error_m"] == metrics_of(sc, "mc")["mean_error_m"]
