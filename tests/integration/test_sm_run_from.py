"""`navtrade run --sm-from DIR/eval.json` takes the measured SM figures of an `sm eval`."""

import json
import math

import pytest

pytest.importorskip("cv2", reason="scene matching needs the vision extra: pip install 'navtrade[vision]'")
from typer.testing import CliRunner  # noqa: E402

import navtrade  # noqa: E402
from navtrade.cli import app as core_app  # noqa: E402
from navtrade.scenematch.cli import app as sm_app  # noqa: E402

runner = CliRunner()


@pytest.fixture(scope="module")
def eval_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("sm_eval")
    # SIFT on cross-band pairs: a non-zero outlier rate, so every figure is exercised
    res = runner.invoke(sm_app, ["eval", "--matcher", "sift", "--pairs", "hard", "--limit", "6", "--out", str(out)])
    assert res.exit_code == 0, res.output
    return out


def test_scenario_takes_accuracy_outliers_and_latency(eval_dir):
    sm = json.loads((eval_dir / "eval.json").read_text())["sm_model"]
    assert 0.0 < sm["outlier_probability"] < 1.0
    sc = navtrade.load_scenario(sm_from=eval_dir / "eval.json")
    assert sc.sm.accuracy_m == pytest.approx(sm["accuracy_m"], rel=1e-12)
    assert sc.sm.outlier_probability == pytest.approx(sm["outlier_probability"], rel=1e-12)
    assert sc.sm.distribution == sm["distribution"]
    # a fix cannot come faster than it is computed: the interval is the latency rounded up to a step
    assert sc.sm.interval_s >= sm["latency_s"] - 1e-9
    assert math.isfinite(sc.sm.interval_s)


def test_run_cli_accepts_the_eval_json(eval_dir):
    res = runner.invoke(core_app, ["run", "--sm-from", str(eval_dir / "eval.json"), "--runs", "2", "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert out["runs"] == 2 and math.isfinite(out["mean_error_m"]) and out["mean_error_m"] > 0.0
