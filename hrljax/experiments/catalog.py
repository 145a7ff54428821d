"""Every ship-steering experiment by name: the thesis's (hierarchical ``h-*`` and flat) and the
evosax variants (``evosax-NAME``, ``h-evosax-NAME``)."""
from __future__ import annotations

from hrljax.experiments.evosax_agents import evosax_experiment, evosax_name
from hrljax.experiments.experiment import Experiment
from hrljax.experiments.flat import flat
from hrljax.experiments.presets import Preset
from hrljax.experiments.ship_steering import ALGORITHMS, FLAT, HIERARCHICAL, hierarchical
from hrljax.precision import PrecisionLike


def experiment(algorithm: str = "h-pgpe", domain: str = "small", preset: str | Preset = "thesis",
               precision: PrecisionLike = None) -> Experiment:
    """Any ship-steering experiment of the thesis by name: hierarchical (``h-*``) or flat, compiled
    with ``precision`` (see :func:`hierarchical`); also ``evosax-NAME`` / ``h-evosax-NAME``, an
    evosax strategy in place of PGPE (:mod:`hrljax.experiments.evosax_agents`, needs evosax)."""
    if evosax_name(algorithm) is not None:
        return evosax_experiment(algorithm, domain, preset, precision)
    if algorithm in HIERARCHICAL:
        return hierarchical(algorithm, domain, preset, precision)
    if algorithm in FLAT:
        return flat(algorithm, domain, preset, precision=precision)
    raise ValueError(f"unknown algorithm {algorithm!r}; choose one of {ALGORITHMS}, evosax-NAME or h-evosax-NAME")
