"""Regression: the presets' numbers are bit-identical to the recorded baseline.

The baseline (``tests/golden/baseline.json``) was recorded with ``tests/golden/record.py``
before the structural refactors; a change may move it only where an issue says so.
With the numpy/scipy versions it was recorded with (``versions.json``) the comparison
is exact; with other builds their SIMD and summation order may move the last bits, so
it is to ``OTHER_BUILD_RTOL``. So are the metrics of a mechanization whose INS is a
compiled loop (``navtrade._strapdown``, issue 13): it sums in another order than the
numpy code the baseline was recorded with (running sums instead of cumsum, its own
quaternion-to-matrix rounding), which moves them by ~1e-12 relative; issue 13 allows 1e-9.
The same holds for the models with a fixed-gain filter (``mems+sm``, ``vn+mems+sm``): their
gain and state recursions are compiled loops (``navtrade.fusion._linear_kernel``, the
discretization in closed form instead of scipy's expm), ~1e-15 relative from the numpy code.
"""

import importlib.util
import json
from pathlib import Path

import pytest

GOLDEN = Path(__file__).parents[1] / "golden"
_spec = importlib.util.spec_from_file_location("record", GOLDEN / "record.py")
record = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(record)


OTHER_BUILD_RTOL = 1e-9
"""Relative; a few thousand roundings of 1e-16 each, far below any change of the model."""
_COMPILED_FILTERS = ("mems+sm", "vn+mems+sm")


@pytest.fixture(scope="module")
def baseline():
    return json.loads((GOLDEN / "baseline.json").read_text())


@pytest.fixture(scope="module")
def same_build():
    return record.library_versions() == json.loads((GOLDEN / "versions.json").read_text())


def _matches(result: dict, recorded: dict, exact: bool) -> bool:
    if exact:  # JSON floats round-trip, so any change of arithmetic shows
        return result == recorded
    return result.keys() == recorded.keys() and all(
        result[k] == pytest.approx(v, rel=OTHER_BUILD_RTOL) if isinstance(v, float) else result[k] == v
        for k, v in recorded.items()
    )


@pytest.mark.parametrize("name, scenario", list(record.scenarios()), ids=lambda v: v if isinstance(v, str) else "")
def test_preset_metrics_are_bit_identical_to_the_baseline(baseline, same_build, name, scenario):
    import navtrade
    from navtrade.mechanization import MECHANIZATIONS

    # the INS of a compiled mechanization (free, in the filters, in lincov's moments), or a compiled filter
    exact = (same_build and MECHANIZATIONS[scenario.ins.mechanization].kernel is None
             and scenario.fusion.model not in _COMPILED_FILTERS)
    assert _matches(navtrade.evaluate(scenario), baseline[f"{name}/mc"], exact)
    if f"{name}/lincov" in baseline:
        from navtrade.analysis import lincov

        assert _matches(lincov.evaluate(scenario, check=False), baseline[f"{name}/lincov"], exact)
