"""Learning algorithms as records of pure functions (see :mod:`hrljax.learners.base`)."""
from hrljax.learners.adaptive import adaptive_step
from hrljax.learners.base import (
    Dataset,
    EpisodeTable,
    Learner,
    StepBuffer,
    compute_dataset,
    no_episode_info,
    no_episode_start,
    valid_mask,
)
from hrljax.learners.cem import CEMState, cem, elite_mask
from hrljax.learners.enac import enac, enac_natural_gradient
from hrljax.learners.evosax_strategy import EvosaxState, evosax_strategy
from hrljax.learners.fixed import FixedPolicyState, fixed_policy
from hrljax.learners.gpomdp import GPOMDPState, episode_indices, gpomdp, gpomdp_gradient
from hrljax.learners.pgpe import PGPEState, pgpe, pgpe_gradient
from hrljax.learners.reinforce import episode_scores, episode_sums, reinforce, reinforce_gradient
from hrljax.learners.reps import ETA_MIN, reps, reps_dual, reps_dual_grad, reps_eta, reps_weights
from hrljax.learners.rwr import masked_max, rwr, rwr_weights, weighted_mle_learner
from hrljax.learners.td import (
    HeldTransition,
    TDState,
    q_learning,
    sarsa_lambda,
    td_learner,
    td_update,
    watkins_q_lambda,
)

__all__ = [
    "CEMState",
    "Dataset",
    "ETA_MIN",
    "EpisodeTable",
    "EvosaxState",
    "FixedPolicyState",
    "GPOMDPState",
    "HeldTransition",
    "Learner",
    "PGPEState",
    "StepBuffer",
    "TDState",
    "adaptive_step",
    "cem",
    "compute_dataset",
    "elite_mask",
    "enac",
    "enac_natural_gradient",
    "episode_indices",
    "episode_scores",
    "episode_sums",
    "evosax_strategy",
    "fixed_policy",
    "gpomdp",
    "gpomdp_gradient",
    "masked_max",
    "no_episode_info",
    "no_episode_start",
    "pgpe",
    "pgpe_gradient",
    "q_learning",
    "reinforce",
    "reinforce_gradient",
    "reps",
    "reps_dual",
    "reps_dual_grad",
    "reps_eta",
    "reps_weights",
    "rwr",
    "rwr_weights",
    "sarsa_lambda",
    "td_learner",
    "td_update",
    "valid_mask",
    "watkins_q_lambda",
    "weighted_mle_learner",
]
