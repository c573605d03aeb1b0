"""SB3 callbacks that add model-based experience (MPC and iLQG episodes, imagination rollouts) to an algorithm's replay
data."""

from sb3_naf.callbacks.imagination import ImaginationRolloutCallback
from sb3_naf.callbacks.learned_models import LearnedILQGCallback, TimeIndexedController
from sb3_naf.callbacks.mpc_episodes import MPCEpisodeCallback, default_mpc_factory
from sb3_naf.callbacks.recipes import MBPO_TASKS, mbpo, mbpo_rollout_length, mbpo_task_kwargs, naf_imagination

__all__ = [
    "MBPO_TASKS",
    "ImaginationRolloutCallback",
    "LearnedILQGCallback",
    "MPCEpisodeCallback",
    "TimeIndexedController",
    "default_mpc_factory",
    "mbpo",
    "mbpo_rollout_length",
    "mbpo_task_kwargs",
    "naf_imagination",
]
