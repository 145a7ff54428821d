"""Learning algorithms as records of pure functions (see :mod:`hrljax.learners.base`)."""
from hrljax.learners.adaptive import adaptive_step
from hrljax.learners.base import (
    Dataset,
    EpisodeTable,
    Learner,
    StepBuffer,
    no_episode_info,
    no_episode_start,
    valid_mask,
)
from hrljax.learners.gpomdp import GPOMDPState, episode_indices, gpomdp, gpomdp_gradient
from hrljax.learners.pgpe import PGPEState, pgpe, pgpe_gradient

__all__ = [
    "Dataset",
    "EpisodeTable",
    "GPOMDPState",
    "Learner",
    "PGPEState",
    "StepBuffer",
    "adaptive_step",
    "episode_indices",
    "gpomdp",
    "gpomdp_gradient",
    "no_episode_info",
    "no_episode_start",
    "pgpe",
    "pgpe_gradient",
    "valid_mask",
]
