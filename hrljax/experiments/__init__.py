"""The thesis's experiments as library functions."""
from hrljax.experiments.presets import CORRECTED, DEFAULT_PRECISION, PRESETS, THESIS, Preset, get_preset
from hrljax.experiments.mode_switching import mode_switching_experiment
from hrljax.experiments.catalog import experiment
from hrljax.experiments.ship_steering import ALGORITHMS, DOMAINS, FLAT, HIERARCHICAL, Experiment, hierarchical

__all__ = ["ALGORITHMS", "CORRECTED", "DEFAULT_PRECISION", "DOMAINS", "Experiment", "FLAT", "mode_switching_experiment", "HIERARCHICAL", "PRESETS", "Preset", "THESIS",
           "experiment", "get_preset", "hierarchical"]
