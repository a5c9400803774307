"""Compile every numba kernel into its disk cache (``cache=True``) before the test workers start.

Run by tests/conftest.py in pytest-xdist's controller (README, development): on a fresh clone
the cache is empty, and without this each worker would compile the same kernels at once
(the same work twice; numba's atomic file replacement keeps the cache sound either way).
``python tests/warm_numba.py PART``: the ESKF's kernels (``eskf``) and the rest (``linear``)
are compiled by two processes side by side; they share only the small IMU-error and metrics
kernels. Cheap once the cache is warm: every build is a load, the flights are short.
"""

import importlib.util
import itertools
import sys
import tempfile
from pathlib import Path

import navtrade
from navtrade.choices import FUSION_MODELS
from navtrade.cli import app
from navtrade.experiments import montecarlo as mc
from navtrade.mechanization import MECHANIZATIONS

LOG = Path(__file__).parent / "data" / "ulog" / "sample_log_small.ulg"


def _simulate(models) -> None:
    def flight(duration_s):
        return {"trajectory.phases": [{"duration_s": duration_s, "body_rate_dps": [0.0, 0.0, 1.0]}]}

    # 1 run of 20 s: the serial builds; 64 runs of 200 s (10 Hz IMU): over
    # mechanization._PARALLEL_STEPS run-steps, the threaded ones
    for mechanization, model, (duration_s, runs) in itertools.product(MECHANIZATIONS, models, ((20.0, 1), (200.0, 64))):
        scenario = navtrade.load_scenario(overrides=flight(duration_s) | {
            "ins.mechanization": mechanization, "fusion.model": model, "montecarlo.runs": runs})
        mc.simulate(scenario, keep_runs=1)
        mc.evaluate(scenario)


def eskf() -> None:
    _simulate(["eskf"])
    # the replay's ESKF, its updates made outside the compiled loop (inject)
    app(["replay", str(LOG), "--gnss-denied-from", "3", "--sm-interval-s", "2", "--sm-accuracy-m", "10", "--json"],
        standalone_mode=False)
    if importlib.util.find_spec("cv2") and importlib.util.find_spec("rasterio"):  # the vision extra
        # the ESKF with scene matching over map images (tests/integration/test_sm_inloop_run.py's flight)
        app(["run", "--set", "trajectory.initial_position_m=[-300.0, -400.0, -554.0]",
             "--set", "trajectory.initial_velocity_mps=[0.0, 20.0, 0.0]",
             "--set", "trajectory.initial_attitude_deg=[0.0, 0.0, 90.0]", "--set", "trajectory.phases=[{duration_s = 30.0}]",
             "--set", "sm.source=images", "--set", "sm.interval_s=10", "--set", "map.path=rgbn.tif",
             "--set", "map.band=1", "--set", "map.image_band=2", "--set", "sm.accuracy_m=5",
             "--runs", "2", "--model", "eskf", "--json"], standalone_mode=False)


def linear() -> None:
    _simulate([m for m in FUSION_MODELS if m != "eskf"])
    # a sweep: the filters read the cached (read-only) free-INS errors
    with tempfile.TemporaryDirectory() as out:
        app(["sweep", "--set", "trajectory.phases=[{duration_s=20.0}]", "--vary", "sm.interval_s=5,10", "--runs", "2",
             "--model", "mems+sm", "--model", "vn+mems+sm", "--out", f"{out}/s.nc"], standalone_mode=False)


if __name__ == "__main__":
    {"eskf": eskf, "linear": linear}[sys.argv[1]]()
