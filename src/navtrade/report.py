"""``navtrade reproduce``: every figure of the paper, and its claims beside ours.

Each claim row says what the paper states, its number, ours, whether it holds,
and whether the preset was *fitted* to it (then it cannot count as evidence) or
it is *predicted*. The physical study repeats the key results with a
gravity-coupled INS, datasheet-style noise, random biases and the ESKF.
"""

from __future__ import annotations

import base64
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import xarray as xr

from navtrade import __version__, labels, plots
from navtrade._cache import total_budget
from navtrade.analysis import critical
from navtrade.config import LINEAR_MODELS, Scenario, load_scenario
from navtrade.experiments import montecarlo as mc
from navtrade.experiments import sweep as sweeps


@dataclass(frozen=True)
class Plan:
    """Grids and run counts of one reproduction."""

    runs: int
    fig3a_interval_s: list
    grade_grid: list
    fig4_interval_s: list
    fig6_interval_s: list
    fig6b_interval_s: list
    fig7_grades: list
    fig7_accuracy_m: list
    fig7_interval_s: list
    physical_interval_s: list
    physical_runs: int
    random_phase_runs: int
    random_phase_grades: list
    fig4_runs: int
    engine: str
    """Engine of the critical SM times (Figs. 6a, 7): ``lincov`` is exact for the linear paper
    filters (aligned fixes, paper IMU terms), so a quick run needs no runs to be right."""


QUICK = Plan(
    runs=8,
    fig3a_interval_s=[1, 5, 10, 20, 40, 60, 80, 100],
    grade_grid=[10, 50, 100, 150, 200],
    fig4_interval_s=[5, 10, 20, 40, 60, 100],
    fig6_interval_s=list(range(10, 260, 10)),  # the full grid: on a 20 s grid the lumps move the crossing
    fig6b_interval_s=list(range(10, 260, 20)),
    fig7_grades=[100, 115, 130, 145, 160, 185],
    fig7_accuracy_m=[10, 50],
    fig7_interval_s=list(range(10, 420, 20)),
    physical_interval_s=[10, 50, 100, 200],
    physical_runs=8,
    random_phase_runs=16,
    random_phase_grades=[110, 130, 150, 170, 185],
    fig4_runs=100,  # as the full run: the 50 m row is within 2 % of its bound (see fig4)
    engine="lincov",
)
FULL = Plan(
    runs=30,
    fig3a_interval_s=[1, 2, 5, 10, 20, 30, 40, 50, 60, 70, 80, 90, 100],
    grade_grid=list(range(10, 210, 10)),
    fig4_interval_s=[1, 2, 5, 10, 20, 30, 40, 60, 80, 100],
    fig6_interval_s=list(range(10, 260, 10)),
    fig6b_interval_s=list(range(10, 260, 10)),
    fig7_grades=list(range(100, 190, 5)),
    fig7_accuracy_m=[10, 30, 50],
    fig7_interval_s=list(range(10, 410, 10)),
    physical_interval_s=[10, 20, 50, 100, 150, 200],
    physical_runs=30,
    random_phase_runs=120,
    random_phase_grades=list(range(100, 190, 10)),
    fig4_runs=100,
    engine="mc",
)


@dataclass
class Claim:
    figure: str
    statement: str
    paper: str
    ours: str
    holds: bool | None
    kind: str  # fitted | predicted | new
    engine: str = "mc"  # what produced "ours": mc (Monte Carlo) | lincov (exact moments)

    def row(self) -> str:
        verdict = {True: "yes", False: "**no**", None: "n/a"}[self.holds]
        cells = (self.figure, self.statement, self.paper, self.ours, verdict, self.kind, self.engine)
        return "| " + " | ".join(cells) + " |"


@dataclass
class Reproduction:
    claims: list[Claim] = field(default_factory=list)
    figures: list[tuple[str, str]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


def _f(value: float | None, unit: str = "m") -> str:
    return "none in range" if value is None or not math.isfinite(value) else f"{value:.1f} {unit}"


def _within(ours: float | None, paper: float, factor: float) -> bool:
    return ours is not None and paper / factor <= ours <= paper * factor


CROSSING_MODELS = ("mems+sm", "vn+mems+sm")
"""The two models whose mean-error curves cross (Figs. 6-7)."""
FIG7_VARIED = {"imu.grade", "sm.accuracy_m", "sm.interval_s"}


class Reproducer:
    """Runs the figures one by one, collecting claims; ``advance`` reports progress."""

    def __init__(self, out: Path, plan: Plan, base: Scenario, advance: Callable[[int], None] | None = None):
        self.out, self.plan, self.advance = out, plan, advance
        self.base = base.with_overrides({"montecarlo.runs": plan.runs})
        self.result = Reproduction()
        out.mkdir(parents=True, exist_ok=True)

    def _figure(self, fig, name: str, caption: str, title: str) -> None:
        """Save ``fig`` titled ``title`` (:func:`navtrade.labels.scenario_title`) with its caption."""
        plots.save(fig, self.out / name, title)
        self.result.figures.append((name, caption))

    def _claim(
        self, *, figure: str, statement: str, paper: str, ours: str, holds: bool | None, kind: str, engine: str = "mc"
    ) -> None:
        self.result.claims.append(Claim(figure, statement, paper, ours, holds, kind, engine))

    def _sweeps(self, *grids: tuple[Scenario, dict]) -> list[xr.Dataset]:
        """Sweeps of both crossing models, one per (base, axes), run as one (shared INS per IMU)."""
        built = [sweeps.build_grid(base, axes, CROSSING_MODELS) for base, axes in grids]
        return sweeps.run_sweeps(built, progress=self.advance)

    def fig2(self) -> None:
        scenario = self.base.with_overrides(
            {"imu.grade": 10, "sm.interval_s": 5, "sm.accuracy_m": 10, "vo.period_s": 1, "montecarlo.runs": 1}
        )
        results = {m: mc.simulate(scenario.with_overrides({"fusion.model": m}), bounds=False) for m in LINEAR_MODELS}
        self._figure(
            plots.error_vs_time_panels(results),
            "fig2_error_vs_time.png",
            "Fig. 2: X/Y error against time of MEMS, MEMS+SM, VN+MEMS+SM (one run).",
            f"Fig. 2: {labels.scenario_title(scenario, LINEAR_MODELS)}, VO {scenario.vo.period_s:g} s",
        )
        mems = results["mems"].error_n.isel(run=0)
        norm = np.hypot(mems.sel(axis="north"), mems.sel(axis="east")).values
        self._claim(
            figure="2a", statement="MEMS alone: the error keeps growing", paper="grows",
            ours=f"{norm[5000]:.0f} m at 500 s, {norm[-1]:.0f} m at 1000 s",
            holds=bool(norm[-1] > norm[5000] > norm[1000]), kind="predicted",
        )
        mean = {m: float(ds.mean_error_m) for m, ds in results.items()}
        ratio = max(mean["mems+sm"], mean["vn+mems+sm"]) / mean["mems"]
        self._claim(
            figure="2b-c", statement="MEMS+SM and VN+MEMS+SM reduce the error significantly", paper="significantly",
            ours=f"{mean['mems+sm']:.1f} / {mean['vn+mems+sm']:.1f} m vs {mean['mems']:.0f} m",
            holds=bool(ratio < 0.2), kind="predicted",
        )

    def fig3_5(self) -> None:
        p = self.plan
        a, b, c = self._sweeps(
            (self.base.with_overrides({"imu.grade": 50}),
             {"sm.interval_s": p.fig3a_interval_s, "sm.accuracy_m": [10, 50, 100]}),
            (self.base.with_overrides({"sm.accuracy_m": 30}),
             {"imu.grade": p.grade_grid, "sm.interval_s": [10, 30, 60, 100]}),
            (self.base.with_overrides({"sm.interval_s": 60}),
             {"imu.grade": p.grade_grid, "sm.accuracy_m": [10, 30, 50, 100]}),
        )
        for number, model in (("3", "mems+sm"), ("5", "vn+mems+sm")):
            self._figure(
                plots.metric_lines(a, "sm.interval_s", "sm.accuracy_m", model),
                f"fig{number}a.png",
                f"Fig. {number}a: {plots.style(model)['label']}, k = 50: mean error against SM time.",
                f"Fig. {number}a: {labels.sweep_title(a, models=[model])}",
            )
            self._figure(
                plots.metric_lines(b, "imu.grade", "sm.interval_s", model),
                f"fig{number}b.png",
                f"Fig. {number}b: {plots.style(model)['label']}, SM 30 m: mean error against MEMS accuracy.",
                f"Fig. {number}b: {labels.sweep_title(b, models=[model])}",
            )
            self._figure(
                plots.metric_lines(c, "imu.grade", "sm.accuracy_m", model),
                f"fig{number}c.png",
                f"Fig. {number}c: {plots.style(model)['label']}, SM time 60 s: mean error against MEMS accuracy.",
                f"Fig. {number}c: {labels.sweep_title(c, models=[model])}",
            )
        t0, t1 = p.fig3a_interval_s[0], p.fig3a_interval_s[-1]

        def pick(ds, model, interval, accuracy):
            return float(ds.mean_error_m.sel({"model": model, "sm.interval_s": interval, "sm.accuracy_m": accuracy}))

        lo, hi = pick(a, "mems+sm", t0, 100), pick(a, "mems+sm", t1, 100)
        self._claim(
            figure="3a", statement=f"MEMS+SM, k=50, SM 100 m: ~25 m at short, ~250 m at long SM time ({t0}-{t1} s)",
            paper="25 / 250 m", ours=f"{lo:.1f} / {hi:.1f} m", holds=_within(lo, 25, 2) and _within(hi, 250, 2),
            kind="predicted",
        )
        lo, hi = pick(a, "mems+sm", t0, 10), pick(a, "mems+sm", t1, 10)
        self._claim(
            figure="3a/5a", statement=f"MEMS+SM, k=50, SM 10 m: 1 m at {t0} s", paper="1 m", ours=f"{lo:.1f} m",
            holds=_within(lo, 1, 2), kind="predicted",
        )
        self._claim(
            figure="3a/5a", statement="MEMS+SM, k=50, SM 10 m: ~40 m at 100 s", paper="40 m", ours=f"{hi:.1f} m",
            holds=_within(hi, 40, 1.1), kind="fitted (gyro unit)",
        )
        vlo, vhi = pick(a, "vn+mems+sm", t0, 10), pick(a, "vn+mems+sm", t1, 10)
        self._claim(
            figure="5a", statement=f"VN+MEMS+SM, k=50, SM 10 m: 1 m at {t0} s to ~100 m at 100 s", paper="1 / 100 m",
            ours=f"{vlo:.1f} / {vhi:.1f} m", holds=_within(vlo, 1, 2) and _within(vhi, 100, 2), kind="predicted",
        )
        self._claim(
            figure="5a", statement="with accurate SM (10 m) VN+MEMS+SM is much worse than MEMS+SM",
            paper="much higher", ours=f"{vhi / hi:.1f}x at 100 s", holds=bool(vhi / hi > 1.5), kind="predicted",
        )
        band = b.mean_error_m.sel({"model": "mems+sm", "sm.interval_s": 10})
        self._claim(
            figure="3b", statement="MEMS+SM, short SM time (10 s), SM 30 m: 10-30 m whatever the MEMS accuracy",
            paper="10-30 m", ours=f"{float(band.min()):.1f}-{float(band.max()):.1f} m",
            holds=bool(float(band.min()) >= 5 and float(band.max()) <= 30), kind="predicted",
        )
        vband = b.mean_error_m.sel({"model": "vn+mems+sm", "sm.interval_s": 10})
        self._claim(
            figure="5b-c", statement="VN+MEMS+SM, SM time 10 s: under 25 m whatever the MEMS accuracy",
            paper="< 25 m", ours=f"max {float(vband.max()):.1f} m", holds=bool(float(vband.max()) < 25),
            kind="predicted",
        )
        ratio = (vband / band).values
        self._claim(
            figure="3c/5c", statement="at short SM time both models give about the same error", paper="about equal",
            ours=f"VN/MEMS ratio {ratio.min():.2f}-{ratio.max():.2f}",
            holds=bool(ratio.min() > 0.67 and ratio.max() < 1.5), kind="predicted",
        )
        for name, ds in (("fig3_5a", a), ("fig3_5b", b), ("fig3_5c", c)):
            sweeps.write(ds, self.out / f"{name}.nc")

    def fig4(self) -> None:
        base = self.base.with_overrides(
            {"imu.grade": 50, "fusion.model": "mems+sm", "montecarlo.runs": self.plan.fig4_runs},
        )
        cases = [{"sm.interval_s": t} for t in self.plan.fig4_interval_s]
        # Monte Carlo even in a quick run: at SM accuracies of 250 m and more the Gaussian
        # treatment of the uniform fixes puts lincov ~3 % off, enough to flip the 50 m row;
        # quick and full share the runs and seed, so their values at 10 s are identical
        results = [
            r.as_dict("critical_accuracy_m")
            for r in critical.critical_accuracy(base, cases, [10, 30, 50], progress=self.advance)
        ]
        self._figure(
            plots.critical_accuracy(results),
            "fig4_critical_accuracy.png",
            "Fig. 4: MEMS+SM, k = 50: SM accuracy giving a mean error of 10/30/50 m, with 95 % intervals.",
            f"Fig. 4: {labels.scenario_title(base, varied={'sm.interval_s', 'sm.accuracy_m'})}",
        )
        at10 = {r["target_error_m"]: r["critical_accuracy_m"] for r in results if r["sm.interval_s"] == 10}
        for target, paper in ((10, 160), (30, 240), (50, 310)):
            ours = at10.get(float(target))
            self._claim(
                figure="4", statement=f"critical SM accuracy at 10 s for a {target} m mean error", paper=f"{paper} m",
                ours=_f(ours), holds=_within(ours, paper, 1.15), kind="predicted",
            )
        falling = []
        for target in (10.0, 30.0, 50.0):
            series = [
                r["critical_accuracy_m"]
                for r in results
                if r["target_error_m"] == target and r["critical_accuracy_m"] is not None
            ]
            falling.append(all(x >= y for x, y in zip(series, series[1:])))
        self._claim(
            figure="4", statement="the required SM accuracy tightens as the SM time grows", paper="falls with time",
            ours="falls" if all(falling) else "not monotone", holds=all(falling), kind="predicted",
        )
        self.result.notes.append(
            "Fig. 4: the paper's 160/240/310 m rise as 1 : 1.5 : 1.9 for 10/30/50 m targets, i.e. a mean error "
            "growing like accuracy^2.5. "
            "A linear filter on SM fixes gives an error at most linear in the fix accuracy (concave with the "
            "INS floor), so the "
            "10 m and 50 m targets cannot both be met; see docs/models.md."
        )
        self.fig4_results = results

    def fig6(self) -> None:
        base = self.base.with_overrides({"imu.grade": 150, "sm.accuracy_m": 50})
        engine = self.plan.engine
        runs = critical.crossing_data(base, self.plan.fig6b_interval_s, progress=self.advance)  # 6b: spread needs runs
        data = runs if engine == "mc" else critical.crossing_data(base, self.plan.fig6_interval_s, engine=engine)
        self._figure(
            plots.crossing(data),
            "fig6a_crossing.png",
            f"Fig. 6a: k = 150, SM 50 m: both models' mean error against SM time ({engine}), 4th-order fits, "
            "crossing.",
            f"Fig. 6a: {labels.scenario_title(base, CROSSING_MODELS, {'sm.interval_s'}, engine)}",
        )
        self._figure(
            plots.crossing(runs, std=True),
            "fig6b_std.png",
            "Fig. 6b: across-run standard deviation of the run mean error.",
            f"Fig. 6b: {labels.scenario_title(base, CROSSING_MODELS, {'sm.interval_s'})}",
        )
        poly, direct = data.crossings()
        self._claim(
            figure="6a",
            statement="VN+MEMS+SM and MEMS+SM cross at an SM time of 135 s (k=150, SM 50 m), 4th-order fits",
            paper="135 s", ours=_f(poly, "s"), holds=_within(poly, 135, 1 + 15 / 135), kind="fitted (VO error)",
            engine=engine,
        )
        self._claim(
            figure="6a", statement="the same crossing from the mean-error curves directly", paper="135 s",
            ours=_f(direct, "s"), holds=_within(direct, 135, 1 + 15 / 135), kind="predicted", engine=engine,
        )
        diff = data.candidate.mean(0) - data.reference.mean(0)
        t = data.interval_s
        mid, late = diff[(t >= 40) & (t <= 110)], diff[t >= 170]
        self._claim(
            figure="6a", statement="VN+MEMS+SM is worse below the crossing and better above it",
            paper="worse / better",
            ours=f"worse at {np.mean(mid > 0):.0%} of 40-110 s, better at {np.mean(late < 0):.0%} of >= 170 s",
            holds=bool(np.mean(mid > 0) >= 0.8 and np.mean(late < 0) >= 0.8), kind="predicted", engine=engine,
        )
        sd_ref, sd_cand = runs.reference.std(0, ddof=1), runs.candidate.std(0, ddof=1)
        long = runs.interval_s >= 150
        self._claim(
            figure="6b",
            statement="VO lowers the spread: VN+MEMS+SM has the smaller standard deviation at long SM times",
            paper="smaller", ours=f"smaller at {np.mean(sd_cand[long] < sd_ref[long]):.0%} of >= 150 s",
            holds=bool(np.mean(sd_cand[long] < sd_ref[long]) >= 0.8), kind="predicted",
        )

    def fig7(self) -> list[dict]:
        p = self.plan
        # grade by grade: the SM accuracies of one IMU grade share its cached free INS and VO stage
        cases = [{"imu.grade": g, "sm.accuracy_m": a} for g in p.fig7_grades for a in p.fig7_accuracy_m]
        per_case: dict[tuple, list] = {}
        for r in critical.critical_time(self.base, cases, p.fig7_interval_s, progress=self.advance, engine=p.engine):
            per_case.setdefault((r.fixed["imu.grade"], r.fixed["sm.accuracy_m"]), []).append(r.as_dict("critical_time_s"))
        results = [r for a in p.fig7_accuracy_m for g in p.fig7_grades for r in per_case[g, a]]
        self._figure(
            plots.critical_time(results),
            "fig7_critical_time.png",
            "Fig. 7: critical SM time against MEMS accuracy for each SM accuracy (solid poly4, dashed direct; "
            "bands 95 %).",
            f"Fig. 7: {labels.scenario_title(self.base, CROSSING_MODELS, FIG7_VARIED, p.engine)}",
        )
        direct = [r for r in results if r["method"] == "direct" and r["sm.accuracy_m"] == p.fig7_accuracy_m[-1]]
        pts = [(r["imu.grade"], r["critical_time_s"]) for r in direct if r["critical_time_s"] is not None]
        if len(pts) >= 3:
            g, tc = np.array(pts, float).T
            slope = np.polyfit(np.log(g), np.log(tc), 1)[0]
            ours = f"T* {tc[0]:.0f} s at k={g[0]:.0f} -> {tc[-1]:.0f} s at k={g[-1]:.0f}; T* ~ k^{slope:.2f}"
            holds = bool(np.all(np.diff(tc) < 5.0) and tc[-1] < tc[0])
        else:
            ours, holds = "too few crossings in range", False
        self._claim(
            figure="7",
            statement="the critical SM time falls as the MEMS accuracy value rises (inversely proportional)",
            paper="~ 1/k, k 100-185", ours=ours, holds=holds, kind="predicted", engine=p.engine,
        )
        missing = [r["imu.grade"] for r in direct if r["critical_time_s"] is None]
        if missing:
            self.result.notes.append(
                f"Fig. 7: no crossing within {p.fig7_interval_s[0]}-{p.fig7_interval_s[-1]} s for k = {missing}.",
            )
        self.fig7_results = results
        return results

    def fig7_random_phase(self) -> None:
        """Fig. 7 again with the first fix at a random phase per run: smooth curves."""
        p = self.plan
        base = self.base.with_overrides({"sm.phase": "random", "montecarlo.runs": p.random_phase_runs})
        cases = [{"imu.grade": g, "sm.accuracy_m": 50} for g in p.random_phase_grades]
        grid = list(range(10, 510, 10 if p is FULL else 20))
        results = [
            r.as_dict("critical_time_s")
            for r in critical.critical_time(base, cases, grid, progress=self.advance)
        ]
        self._figure(
            plots.critical_time(results),
            "fig7_random_phase.png",
            f"Fig. 7 with the SM schedule at a random phase per run ({p.random_phase_runs} runs, SM 50 m): the "
            "crossing no longer jumps between fix-timing lumps.",
            f"Fig. 7, random SM phase: {labels.scenario_title(base, CROSSING_MODELS, FIG7_VARIED)}",
        )
        pts = [
            (r["imu.grade"], r["critical_time_s"])
            for r in results
            if r["method"] == "direct" and r["critical_time_s"] is not None
        ]
        if len(pts) >= 3:
            g, tc = np.array(pts, float).T
            slope = np.polyfit(np.log(g), np.log(tc), 1)[0]
            ours = f"T* {tc[0]:.0f} s at k={g[0]:.0f} -> {tc[-1]:.0f} s at k={g[-1]:.0f}; T* ~ k^{slope:.2f}"
            holds = bool(np.all(np.diff(tc) < 0))
        else:
            ours, holds = "too few crossings in range", False
        self._claim(
            figure="7", statement="the same with fixes at a random phase per run (strictly falling)", paper="~ 1/k",
            ours=ours, holds=holds, kind="predicted",
        )
        self.fig7_random_results = results

    def fig8(self) -> None:
        scenario = self.base.with_overrides(
            {"imu.grade": 150, "sm.accuracy_m": 50, "sm.interval_s": 100, "montecarlo.runs": 1},
        )
        growth = {}
        for model, tag in (("mems+sm", "a"), ("vn+mems+sm", "b")):
            ds = mc.simulate(scenario.with_overrides({"fusion.model": model}), bounds=False)
            self._figure(
                plots.error_vs_time({model: ds}),
                f"fig8{tag}.png",
                f"Fig. 8{tag}: {plots.style(model)['label']} X/Y error against time.",
                f"Fig. 8{tag}: {labels.scenario_title(scenario.with_overrides({'fusion.model': model}))}",
            )
            growth[model] = _growth_exponent(ds)
        self._claim(
            figure="8", statement="between fixes MEMS+SM grows faster than linearly, VN+MEMS+SM slower than MEMS+SM",
            paper="exponential vs less so",
            ours=f"growth exponent {growth['mems+sm']:.2f} vs {growth['vn+mems+sm']:.2f}",
            holds=bool(growth["mems+sm"] > 1.3 and growth["vn+mems+sm"] < growth["mems+sm"]), kind="predicted",
        )

    def physical(self) -> None:
        base = load_scenario(preset="physical", overrides={"montecarlo.runs": self.plan.physical_runs})
        models = ["mems+sm", "vn+mems+sm", "eskf"]
        grid = sweeps.build_grid(base, {"sm.interval_s": self.plan.physical_interval_s}, models)
        ds = sweeps.run_sweep(grid, progress=self.advance)
        sweeps.write(ds, self.out / "physical.nc")
        fig = plots.metric_lines_models(ds, "sm.interval_s", models, logy=True,
                                        title="Physical INS (WGS-84, banked turns)")
        self._figure(
            fig,
            "physical_models.png",
            "Physical study: mean error against SM time for the paper's filters on a real INS and for the ESKF.",
            f"Physical INS: {labels.sweep_title(ds, models=models)}",
        )
        table = ds.mean_error_m.sel(model=models)
        worst = {m: float(table.sel(model=m).max()) for m in models}
        short = {m: float(table.sel(model=m).isel({"sm.interval_s": 0})) for m in models}
        diff = (table.sel(model="vn+mems+sm") - table.sel(model="mems+sm")).values
        crossing = critical.first_down_crossing(np.asarray(self.plan.physical_interval_s, float), diff)
        if crossing is not None:
            verdict = f"{crossing:.0f} s"
        elif np.all(diff < 0):
            verdict = f"none: VN+MEMS+SM better at every SM time from {self.plan.physical_interval_s[0]} s"
        else:
            verdict = "none in range"
        self._claim(
            figure="phys", statement="real INS: the paper's VN+MEMS+SM vs MEMS+SM crossing",
            paper="135 s (paper world)", ours=verdict, holds=None, kind="new",
        )
        self._claim(
            figure="phys",
            statement=f"real INS: mean error at SM time {self.plan.physical_interval_s[0]} s "
                      "(MEMS+SM / VN+MEMS+SM / ESKF)",
            paper="-", ours=" / ".join(f"{short[m]:.1f}" for m in models) + " m", holds=None, kind="new",
        )
        self._claim(
            figure="phys",
            statement=f"real INS: worst mean error up to {self.plan.physical_interval_s[-1]} s "
                      "(MEMS+SM / VN+MEMS+SM / ESKF)",
            paper="-", ours=" / ".join(f"{worst[m]:.0f}" for m in models) + " m", holds=None, kind="new",
        )

    def stability(self) -> None:
        rows = []
        sources = (
            ("7", "critical_time_s", getattr(self, "fig7_results", [])),
            ("7 random phase", "critical_time_s", getattr(self, "fig7_random_results", [])),
            ("4", "critical_accuracy_m", getattr(self, "fig4_results", [])),
        )
        for figure, key, results in sources:
            for r in results:
                value = r.get(key)
                if value and r["ci_low"] is not None and r["ci_high"] is not None:
                    rows.append((0.5 * (r["ci_high"] - r["ci_low"]) / value, figure, r))
        if not rows:
            return
        p = self.plan
        text = f"Monte Carlo stability ({p.runs} runs; Fig. 4 {p.fig4_runs}; random phase {p.random_phase_runs}): "
        for figure in dict.fromkeys(fig for _, fig, _ in rows):
            widths = [w for w, fig, _ in rows if fig == figure]
            within = sum(w <= 0.05 for w in widths)
            median_percent = 100 * float(np.median(widths))
            text += (f"Fig. {figure}: {within} of {len(widths)} critical values within +-5 % "
                     f"(95 % half-width, median {median_percent:.1f} %). ")
        worst = sorted(rows, key=lambda row: -row[0])[:3]
        if worst[0][0] > 0.05:
            def case(fig, r):
                keys = ", ".join(f"{k}={v}" for k, v in r.items() if "." in k or k in ("method", "target_error_m"))
                value = r.get("critical_time_s", r.get("critical_accuracy_m"))
                return f"Fig. {fig} {keys}: {value:.0f} [{r['ci_low']:.0f}, {r['ci_high']:.0f}]"

            cases = "; ".join(case(fig, r) for _, fig, r in worst)
            text += (
                f"Widest: {cases}. Fig. 4 and random-phase intervals shrink as 1/sqrt(runs). With fixes aligned "
                "to the flight plan the MEMS+SM curve is lumpy in the SM time (each fix lands at a different point "
                "of the turns), "
                "so near a tie the crossing jumps between lumps; more runs do not remove such a deterministic tie."
            )
        self.result.notes.append(text)


def _growth_exponent(ds: xr.Dataset) -> float:
    """Median slope of log|e| against log(time since the last fix) over the fix intervals."""
    err = np.hypot(ds.error_n.isel(run=0).sel(axis="north"), ds.error_n.isel(run=0).sel(axis="east")).values
    interval = round(100 / float(ds.time[1] - ds.time[0]))
    slopes = []
    for start in range(interval, len(err) - interval, interval):
        tau = np.arange(interval // 4, interval)
        seg = err[start + tau] - err[start]
        if np.all(seg > 0):
            slopes.append(np.polyfit(np.log(tau), np.log(seg), 1)[0])
    return float(np.median(slopes)) if slopes else float("nan")


REPRODUCE_CACHE_BYTES = 64 * 2**20
"""The per-run caches' shared budget during a reproduction: Fig. 4's root finding re-reads
the free-INS errors and SM draws of its 100 runs (~40 MB) at every evaluation; under the
default 32 MB it recomputed the INS each time (3x its cost)."""


def reproduce(
    out: Path, quick: bool = False, advance: Callable[[int], None] | None = None, base: Scenario | None = None,
    log: Callable[[str], None] | None = None,
) -> Reproduction:
    """Run every figure, write ``report.md`` and ``report.html`` to ``out``; ``log`` gets a line
    as each step starts (the lincov steps advance no run count: a log would be silent there)."""
    plan = QUICK if quick else FULL
    rep = Reproducer(Path(out), plan, base or load_scenario(), advance)
    steps = (rep.fig2, rep.fig3_5, rep.fig4, rep.fig6, rep.fig7, rep.fig7_random_phase, rep.fig8, rep.physical,
             rep.stability)
    start = time.monotonic()
    with total_budget(REPRODUCE_CACHE_BYTES):
        for i, step in enumerate(steps):
            if log:
                log(f"reproduce: step {i + 1}/{len(steps)}, {step.__name__}, {time.monotonic() - start:.0f} s elapsed")
            step()
    write_report(rep.result, Path(out), plan, quick)
    return rep.result


def write_report(result: Reproduction, out: Path, plan: Plan, quick: bool) -> None:
    lines = [
        "# navtrade: the paper reproduced",
        "",
        f"navtrade {__version__}, {'quick' if quick else 'full'} run: {plan.runs} Monte Carlo runs per point "
        f"(physical study {plan.physical_runs}).",
        "Kinds: *fitted* claims were used to set a preset number (they cannot confirm the model); *predicted* "
        "claims were not; *new* rows are ours.",
        "Engine: what produced *ours*: `mc` (Monte Carlo) or `lincov` (exact linear covariance analysis of the "
        "linear paper filters).",
        "",
        "| figure | claim | paper | ours | holds | kind | engine |",
        "|---|---|---|---|---|---|---|",
        *(c.row() for c in result.claims),
        "",
        "## Notes",
        "",
        *(f"- {n}" for n in result.notes),
        "",
        "## Figures",
        "",
    ]
    for name, caption in result.figures:
        lines += [f"![{caption}]({name})", "", f"*{caption}*", ""]
    (out / "report.md").write_text("\n".join(lines))
    html_figures = "".join(
        f'<figure><img src="data:image/png;base64,{base64.b64encode((out / n).read_bytes()).decode()}" '
        f'style="max-width:720px"><figcaption>{c}</figcaption></figure>'
        for n, c in result.figures
    )
    rows = "".join(
        f"<tr><td>{c.figure}</td><td>{c.statement}</td><td>{c.paper}</td><td>{c.ours}</td>"
        f"<td>{ {True: 'yes', False: '<b>no</b>', None: 'n/a'}[c.holds]}</td><td>{c.kind}</td><td>{c.engine}</td></tr>"
        for c in result.claims
    )
    notes = "".join(f"<li>{n}</li>" for n in result.notes)
    (out / "report.html").write_text(
        "<!doctype html><html><head><meta charset='utf-8'><title>navtrade reproduction</title>"
        "<style>body{font-family:sans-serif;max-width:1000px;margin:auto}td,th{border:1px solid "
        "#ccc;padding:4px}table{border-collapse:collapse}</style></head><body>"
        f"<h1>navtrade: the paper reproduced</h1><p>{'quick' if quick else 'full'} run, {plan.runs} runs per "
        "point.</p>"
        "<table><tr><th>figure</th><th>claim</th><th>paper</th><th>ours</th><th>holds</th><th>kind</th>"
        "<th>engine</th></tr>"
        f"{rows}</table>"
        f"<h2>Notes</h2><ul>{notes}</ul><h2>Figures</h2>{html_figures}</body></html>"
    )
