import atexit
import os
import shutil
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

import navtrade
from navtrade import _disk_cache

# the truths the tests compute go to a disk cache of this session's own (the CLI's
# subprocesses inherit it), not the user's
os.environ[_disk_cache.CACHE_DIR_ENV] = tempfile.mkdtemp(prefix="navtrade-tests-")
atexit.register(shutil.rmtree, os.environ[_disk_cache.CACHE_DIR_ENV], ignore_errors=True)


@pytest.fixture(scope="session")
def paper():
    """The default scenario (paper preset)."""
    return navtrade.load_scenario()


def level_flight(duration_s: float = 100.0, speed_mps: float = 50.0, **overrides):
    """A straight, level, constant-speed flight heading north with a perfect IMU."""
    base = {
        "trajectory.phases": [{"duration_s": duration_s}],
        "trajectory.initial_velocity_mps": [speed_mps, 0.0, 0.0],
        "imu.grade": 0.0,
        "fusion.model": "mems",
        "montecarlo.runs": 1,
    }
    return navtrade.load_scenario(overrides=base | overrides)


def flicker(samples: int, instability: float, rng: np.random.Generator) -> np.ndarray:
    """Flicker (1/f) rate noise of bias instability B: Kasdin's filter h_k = h_{k-1} (k - 1/2) / k
    on N(0, B^2) white noise gives an Allan floor sqrt(2 ln 2 / pi) B (IEEE Std 952 annex C)."""
    white = np.zeros(2 * samples)
    white[:samples] = instability * rng.standard_normal(samples)
    k = np.arange(1, samples)
    h = np.zeros(2 * samples)
    h[:samples] = np.concatenate([[1.0], np.cumprod((k - 0.5) / k)])
    return np.fft.irfft(np.fft.rfft(white) * np.fft.rfft(h))[:samples]


PAPER_PATH = [  # the paper's seven phases as path phases (banked turns, the same ground track)
    {"duration_s": 100.0, "speed_rate_mps2": 0.5},
    {"duration_s": 90.0, "turn_rate_dps": -1.0},
    {"duration_s": 180.0, "turn_rate_dps": 1.0},
    {"duration_s": 160.0, "turn_rate_dps": 0.0},
    {"duration_s": 180.0, "turn_rate_dps": 1.0},
    {"duration_s": 90.0, "turn_rate_dps": -1.0},
    {"duration_s": 200.0, "turn_rate_dps": 0.0},
]


def pytest_sessionstart(session):
    """Under pytest-xdist, fill the numba disk cache in the controller before the workers start
    (tests/warm_numba.py; README, development): on a fresh clone each worker would otherwise
    compile the same kernels at the same time."""
    config = session.config
    if hasattr(config, "workerinput") or not getattr(config.option, "numprocesses", None):
        return  # a worker, or a run without workers: kernels compile on first use as usual
    script, parts = Path(__file__).with_name("warm_numba.py"), ("eskf", "linear")
    with ThreadPoolExecutor(len(parts)) as pool:  # its parts side by side (they compile different kernels)
        runs = list(pool.map(lambda part: subprocess.run([sys.executable, str(script), part], capture_output=True,
                                                         text=True), parts))
    for part, warm in zip(parts, runs):
        if warm.returncode != 0:
            raise pytest.UsageError(f"tests/warm_numba.py {part} failed (exit {warm.returncode}):\n{warm.stderr}")
