"""Functional environments (gymnax style, one experiment, no auto-reset)."""
from hrljax.envs.base import ACTION_KINDS, Environment
from hrljax.envs.contract import check_env
from hrljax.envs.gymnax_env import from_gymnax  # imports gymnax only when called
from hrljax.envs.ship_steering import ShipState, ShipSteeringParams, ship_steering, wrap_angle
from hrljax.envs.switched import switched_integrator

__all__ = ["ACTION_KINDS", "Environment", "ShipState", "ShipSteeringParams", "check_env", "from_gymnax", "ship_steering",
           "switched_integrator", "wrap_angle"]
