"""The cost model's structure: units of work, what they count, and the critical searches'
evaluation counts against the searches themselves (on synthetic curves: no timing)."""

import math

import pytest

import navtrade
from navtrade.analysis import critical, inverse
from navtrade.errors import ScenarioError
from navtrade.experiments import plan
from navtrade.experiments.sweep import build_grid, parse_vary

MODELS = ("mems", "mems+sm", "vn+mems+sm", "eskf")
SHORT = [{"duration_s": 20.0, "body_rate_dps": [0.0, 0.0, 1.0]}]


def scenario(**overrides):
    return navtrade.load_scenario(overrides=overrides)


def test_work_adds_scales_and_prices_by_the_one_table():
    a, b = plan.Work(cell=2, chunk=1), plan.Work(cell=1, truth_imu_sample=10)
    assert a + b == {"cell": 3, "chunk": 1, "truth_imu_sample": 10}
    assert 2 * a == a * 2 == {"cell": 4, "chunk": 2}
    assert (a + b).seconds == pytest.approx(
        3 * plan.UNIT_COST_S["cell"] + plan.UNIT_COST_S["chunk"] + 10 * plan.UNIT_COST_S["truth_imu_sample"])


@pytest.mark.parametrize("model", MODELS)
def test_every_unit_counted_has_a_cost(model):
    sc = scenario(**{"fusion.model": model, "montecarlo.runs": 3})
    works = [*plan.run_work(sc), plan.scenario_work(sc), plan.fixed_work([sc]), plan.filter_work(sc)]
    assert {u for w in works for u in w} <= set(plan.UNIT_COST_S)
    assert plan.scenario_cost_s(sc) == plan.scenario_work(sc).seconds > 0


def test_grid_estimate_is_its_chunks_plus_its_fixed_work():
    base = scenario(**{"montecarlo.runs": 7, "trajectory.phases": SHORT})
    grid = build_grid(base, parse_vary(["sm.interval_s=5,10", "imu.grade=50,100"]), ["mems+sm", "vn+mems+sm", "eskf"])
    chunks = plan.plan(grid, 0.01)
    fixed = plan.fixed_work(cell.scenario for cell in grid.cells).seconds
    # the same sum in another order: rounding only
    assert plan.grid_estimate_s(grid, chunks) == pytest.approx(plan.estimate_s(chunks) + fixed, rel=1e-12)
    assert sum(c.stop - c.start for c in chunks if c.cells) >= base.montecarlo.runs


def test_vo_disabled_counts_no_vo_epochs():
    on, off = (scenario(**{"fusion.model": "eskf", "vo.enabled": enabled}) for enabled in (True, False))
    assert plan.epochs(off) == (0, plan.epochs(on)[1]) and plan.epochs(on)[0] == 1000  # 1000 s, 1 s period
    for work in (lambda sc: plan.run_work(sc)[1], plan.call_work, plan.filter_work):
        assert work(on).seconds > work(off).seconds
    assert plan.run_work(off)[1]["eskf_run_event"] == plan.epochs(on)[1]  # the SM fixes alone
    # a model without VO costs the same either way
    mems_on, mems_off = (sc.with_overrides({"fusion.model": "mems+sm"}) for sc in (on, off))
    assert plan.scenario_work(mems_on) == plan.scenario_work(mems_off)


def synthetic(calls, x_of, mean_of, se_m):
    """metrics_of on a known curve of the searched key ``x_of(scenario)``, counting its calls."""
    def metrics_of(sc, engine="mc", std=False):
        calls.append(x_of(sc))
        return {"mean_error_m": mean_of(x_of(sc)), "se_mean_error_m": se_m}
    return metrics_of


def paper_like(e0_m):
    """Mean error against SM accuracy shaped like the paper's (10-100 m reached at 8-240 m)."""
    return lambda a_m: e0_m + 0.6 * a_m**0.93


@pytest.mark.parametrize("targets_m", [[100.0], [10.0, 30.0, 50.0], [3.0], [3.0, 50.0], [6.2]])
def test_accuracy_evaluations_follow_the_search(monkeypatch, targets_m):
    e0_m, se_m, runs = 5.7, 0.4, 5
    calls = []
    monkeypatch.setattr(critical, "metrics_of", synthetic(calls, lambda sc: sc.sm.accuracy_m, paper_like(e0_m), se_m))
    base = scenario(**{"montecarlo.runs": runs})
    critical.critical_accuracy(base, [{}], targets_m)
    counted = len(calls)
    modelled = critical.accuracy_evaluations(targets_m, e0_m, se_m * math.sqrt(runs), runs)
    if all(t <= e0_m - critical.Z95 * se_m for t in targets_m):  # even the best curve misses: a = 0 only
        assert counted == modelled == 1
    else:  # the gate's promise, on the count: Brent's and the bracket's points vary with the curve
        assert 0.5 <= counted / modelled <= 2, (counted, modelled)


def test_accuracy_evaluations_count_each_solve_that_can_meet_its_target():
    one = critical.BRENT_EVALUATIONS
    # runs = 1: the half-width is 1.96 std; the target 10 sits between the curves at a = 0
    assert critical.accuracy_evaluations([10.0], 10.5, 1.0, 1) == 1 + critical.BRACKET_EVALUATIONS + one
    assert critical.accuracy_evaluations([1e9], 10.0, 1.0, 1) == 1 + critical.BRACKET_EVALUATIONS + 3 * one
    assert critical.accuracy_evaluations([1.0, 2.0], 10.0, 1.0, 1) == 1
    met = critical.accuracy_evaluations([1e9], 10.0, 1.0, 1)
    assert critical.accuracy_evaluations([1e9, 2e9], 10.0, 1.0, 1) == met + 3 * one  # the bracket is shared


def test_accuracy_gate_runs_the_pilot_only_between_its_bounds(monkeypatch):
    pilots = []

    def pilot(sc):
        pilots.append(sc)
        return 1e9, 0.0  # every target missed: one evaluation per case

    monkeypatch.setattr(critical, "perfect_fix_error_m", pilot)
    cases = [scenario(**{"montecarlo.runs": 1000, "sm.interval_s": t}) for t in (10.0, 20.0)]
    targets = [10.0, 30.0]
    missed, met = (critical.accuracy_work(cases, targets, [(e, 0.0)] * 2).seconds for e in (math.inf, -math.inf))
    assert met > 10 * missed
    for limit, refused, piloted in ((met * 2, False, False), (missed / 2, True, False), ((missed + met) / 2, False, True)):
        monkeypatch.setattr(plan, "CONFIRM_ABOVE_S", limit)
        pilots.clear()
        if refused:
            with pytest.raises(ScenarioError, match="--yes"):
                critical.cost_gate_accuracy(cases, targets, yes=False)
        else:
            critical.cost_gate_accuracy(cases, targets, yes=False)
        assert bool(pilots) == piloted
    critical.cost_gate_accuracy(cases, targets, yes=True)  # --yes: no estimate at all


@pytest.mark.parametrize("kind, grid", [("interval", [5.0 * k for k in range(1, 41)]), ("grade", [10.0 * k for k in range(1, 31)])])
def test_inverse_evaluations_follow_the_search(monkeypatch, kind, grid):
    key = inverse.SWEPT[kind][0]
    calls = []
    x_of = (lambda sc: sc.sm.interval_s) if kind == "interval" else (lambda sc: sc.imu.grade)
    monkeypatch.setattr(critical, "metrics_of", synthetic(calls, x_of, lambda x: 0.4 * x, 1.5))
    base = scenario(**{"montecarlo.runs": 5})
    targets = [33.3, 50.0]
    inverse.critical_inverse(base, kind, [{}], ["mems+sm"], targets, grid)
    modelled = critical.inverse_evaluations(base, key, grid, len(targets))
    # the three crossings 7 s apart share no bisection point, the model counts a third shared
    assert 0.5 <= len(calls) / modelled <= 2, (len(calls), modelled)
    calls.clear()
    monkeypatch.setattr(critical, "metrics_of", synthetic(calls, x_of, lambda x: 0.4 * x, 0.0))
    inverse.critical_inverse(base, kind, [{}], ["mems+sm"], targets, grid)
    steps = math.ceil(math.log2(50 if kind == "interval" else 64))  # 5 s / 0.1 s, or 64ths
    # no sampling error: the three bisections are one, of floor or ceil log2(n) midpoints
    assert len(grid) + len(targets) * (steps - 1) <= len(calls) <= len(grid) + len(targets) * steps
    assert 0.5 <= len(calls) / modelled <= 2, (len(calls), modelled)
