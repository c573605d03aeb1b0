"""
What :class:`~sb3_naf.callbacks.ImaginationRolloutCallback` refuses, with messages that say what to do instead: its
constructor arguments, and at set-up the algorithm, the env and the dynamics model.
"""

from collections.abc import Callable
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.vec_env import VecEnv

from sb3_naf.common.buffers import ImaginationReplayBuffer
from sb3_naf.common.env_util import TRANSPARENT_VEC_WRAPPERS, vec_env_layers
from sb3_naf.common.schedule import ImaginationSchedule
from sb3_naf.dynamics.base import BufferFittedModel, DynamicsModel, LearnedDynamicsModel


def check_arguments(
    dynamics: Any,
    schedules: dict[str, int | Callable[[int], int]],
    recent_episodes: int,
    model_train_freq: int,
    model_error_freq: int | None,
    target_freq: int,
) -> None:
    """
    Raises ``ValueError`` for a constructor argument out of its range (the parameters are the callback's; those of
    its guards: :func:`check_guard_arguments`).

    :param schedules: ``{"rollout_length": ..., "n_rollouts": ..., "rollout_freq": ...}``, each an int or a schedule
    """
    if model_error_freq is not None and model_error_freq < 1:
        raise ValueError(f"model_error_freq must be >= 1 or None, got {model_error_freq}")
    if target_freq < 0:
        raise ValueError(f"target_freq must be >= 0, got {target_freq}")
    if not (dynamics == "true" or isinstance(dynamics, DynamicsModel)):
        raise ValueError(f"dynamics must be 'true' or a DynamicsModel, got {dynamics!r}")
    for name, value in schedules.items():
        if not callable(value) and int(value) < 1:
            raise ValueError(f"{name} must be >= 1 (or a schedule), got {value}")
    if recent_episodes < 1:
        raise ValueError(f"recent_episodes must be >= 1, got {recent_episodes}")
    if model_train_freq < 1:
        raise ValueError(f"model_train_freq must be >= 1, got {model_train_freq}")


def check_guard_arguments(max_disagreement: float | None, max_validation_error: float | None, validation_size: int) -> None:
    """Raises ``ValueError`` for a guard's constructor argument out of its range (the parameters are the callback's)."""
    if max_disagreement is not None and max_disagreement <= 0:
        raise ValueError(f"max_disagreement must be > 0 or None, got {max_disagreement}")
    if max_validation_error is not None and max_validation_error <= 0:
        raise ValueError(f"max_validation_error must be > 0 or None, got {max_validation_error}")
    if validation_size < 1:
        raise ValueError(f"validation_size must be >= 1, got {validation_size}")


def check_start_sources(controller_starts: Any, agent_starts: bool) -> None:
    """Raises for start sources that give no start, or a ``controller_starts`` that runs no controller episodes."""
    if controller_starts is not None and not callable(getattr(controller_starts, "add_step_listener", None)):
        raise TypeError(
            f"controller_starts must be an MPCEpisodeCallback (or LearnedILQGCallback), got {type(controller_starts).__name__}"
        )
    if not agent_starts and controller_starts is None:
        raise ValueError("agent_starts=False needs controller_starts: rollouts would have no start state")


def check_algorithm(model: BaseAlgorithm) -> None:
    """Refuses an algorithm the callback cannot write imagined rows for: not off-policy, no
    :class:`~sb3_naf.common.buffers.ImaginationReplayBuffer`, or n-step returns."""
    if not isinstance(model, OffPolicyAlgorithm):
        raise TypeError(f"ImaginationRolloutCallback needs an off-policy algorithm, got {type(model).__name__}")
    buffer = model.replay_buffer
    if not isinstance(buffer, ImaginationReplayBuffer):
        raise TypeError(
            "ImaginationRolloutCallback writes imagined transitions into an ImaginationReplayBuffer (sb3_naf.common."
            f"buffers), which keeps them apart from the real ones; the algorithm has a {type(buffer).__name__}. "
            "Build it with replay_buffer_class=ImaginationReplayBuffer, or **paper_schedule(I, l) for Algorithm 2's "
            "update schedule (HER and n-step buffers are not supported with imagination)"
        )
    if getattr(model, "n_steps", 1) != 1:
        raise ValueError("ImaginationRolloutCallback needs n_steps=1: imagined rollouts are written as 1-step rows")


def check_schedule(schedule: ImaginationSchedule, model: OffPolicyAlgorithm) -> None:
    """Refuses the paper schedule (no ``real_ratio``) with ``gradient_steps=-1``, which has no fixed I."""
    if schedule.real_ratio is None and model.gradient_steps < 0:
        raise ValueError(
            "The paper schedule takes I real and I * l imagined minibatches per train() call: gradient_steps=-1 "
            "(one update per env step collected) has no fixed I. Pass gradient_steps=I >= 1 (paper_schedule(I, l))"
        )


def check_env(env: VecEnv) -> None:
    """Refuses non-``Box`` observations and VecEnv wrappers that change the observations the model would see."""
    if not isinstance(env.observation_space, spaces.Box):
        raise ValueError(f"ImaginationRolloutCallback needs a Box observation space, got {env.observation_space}")
    for layer in vec_env_layers(env):
        if not isinstance(layer, TRANSPARENT_VEC_WRAPPERS):
            raise ValueError(
                f"ImaginationRolloutCallback cannot imagine through the VecEnv wrapper {type(layer).__name__}: the "
                "stored observations would not be the model's"
            )


def measures_disagreement(dynamics: Any) -> bool:
    """:return: whether ``dynamics`` is a learned model that overrides ``disagreement`` (what ``max_disagreement`` needs)"""
    return isinstance(dynamics, LearnedDynamicsModel) and (
        type(dynamics).disagreement is not LearnedDynamicsModel.disagreement
    )


def check_dynamics(
    dynamics: DynamicsModel, env: Any, max_validation_error: float | None, max_disagreement: float | None
) -> None:
    """
    Refuses a dynamics model the callback cannot refit or guard as asked, or whose actions or observations are not
    the env's.

    :param dynamics: the callback's model
    :param env: the training VecEnv
    :param max_validation_error: the callback's (needs a :class:`~sb3_naf.dynamics.BufferFittedModel`)
    :param max_disagreement: the callback's (needs a model that overrides ``disagreement``)
    """
    if not isinstance(dynamics, LearnedDynamicsModel) and callable(getattr(dynamics, "fit_replay_buffer", None)):
        raise TypeError(
            f"{type(dynamics).__name__} has a fit_replay_buffer method but is not a BufferFittedModel: subclass "
            "sb3_naf.dynamics.BufferFittedModel (or LearnedDynamicsModel for a model fitted elsewhere), so that "
            "the callback refits it and waits for its first fit"
        )
    if max_validation_error is not None and not isinstance(dynamics, BufferFittedModel):
        raise ValueError(
            "max_validation_error checks a model the callback refits on the replay buffer (a BufferFittedModel such "
            f"as EnsembleModel), got {dynamics!r}"
        )
    if max_disagreement is not None and not measures_disagreement(dynamics):
        raise ValueError(
            "max_disagreement needs a model that measures its disagreement (an EnsembleModel or a TVLGModel), "
            f"got {dynamics!r}"
        )
    action_shape = env.action_space.shape
    if dynamics.action_dim != int(np.prod(action_shape)):
        raise ValueError(
            f"The dynamics model has action_dim={dynamics.action_dim}, the env's actions have shape {action_shape}"
        )
    # a model on observations may keep more in its state than the observation (TVLGModel: [x, t]): its
    # observation_dim is what it predicts
    observation_dim = int(getattr(dynamics, "observation_dim", dynamics.state_dim))
    if not dynamics.records_simulator_state and observation_dim != int(np.prod(env.observation_space.shape)):
        raise ValueError(
            f"The dynamics model's observations have {observation_dim} entries, the env's observations have shape "
            f"{env.observation_space.shape}: a model learned on observations must predict the env's observations"
        )
