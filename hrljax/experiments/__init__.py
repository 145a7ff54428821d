"""The thesis's experiments as library functions."""
from hrljax.experiments.presets import CORRECTED, PRESETS, THESIS, Preset, get_preset
from hrljax.experiments.ship_steering import ALGORITHMS, DOMAINS, HIERARCHICAL, Experiment, experiment, hierarchical

__all__ = ["ALGORITHMS", "CORRECTED", "DOMAINS", "Experiment", "HIERARCHICAL", "PRESETS", "Preset", "THESIS",
           "experiment", "get_preset", "hierarchical"]
