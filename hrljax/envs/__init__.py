"""Functional environments (gymnax style, one experiment, no auto-reset)."""
from hrljax.envs.base import Environment
from hrljax.envs.ship_steering import ShipState, ShipSteeringParams, ship_steering, wrap_angle
from hrljax.envs.switched import switched_integrator

__all__ = ["Environment", "ShipState", "ShipSteeringParams", "ship_steering", "switched_integrator", "wrap_angle"]
