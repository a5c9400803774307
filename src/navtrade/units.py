"""Every unit conversion constant of the package, once."""

import math

DEG = math.pi / 180.0
"""rad per degree."""
HOUR_S = 3600.0
DPH = DEG / HOUR_S
"""rad/s per deg/h."""
DPSH = DEG / math.sqrt(HOUR_S)
"""rad/sqrt(s) per deg/sqrt(h) (angle random walk)."""
MPSPH = 1.0 / math.sqrt(HOUR_S)
"""m/s/sqrt(s) per m/s/sqrt(h) (velocity random walk)."""
G0_MPS2 = 9.80665
"""Standard gravity, m/s^2."""
UG = 1e-6 * G0_MPS2
"""m/s^2 per micro-g."""
