import pytest

import navtrade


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
