"""Monte Carlo simulation and parameter sweeps."""
