"""
The constructor arguments of :class:`~sb3_naf.dynamics.EnsembleModel` checked and resolved: the spaces and sizes, the
termination rule, the reward function and the env's id and kwargs (:meth:`~sb3_naf.dynamics.EnsembleModel.from_env`).
"""

from typing import Any

import gymnasium as gym
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv

from sb3_naf.common.env_util import registered_spec
from sb3_naf.dynamics.rewards import ObservationRewardFn, TerminationFn, observation_reward_fn
from sb3_naf.dynamics.terminations import observation_termination_fn


def check_spaces_and_sizes(
    observation_space: spaces.Space, action_space: spaces.Space, n_members: int, n_elites: int, batch_size: int
) -> None:
    """:raises ValueError: unless both spaces are flat ``Box``es, 1 <= n_elites <= n_members and batch_size >= 1"""
    for name, space in (("observation", observation_space), ("action", action_space)):
        if not isinstance(space, spaces.Box) or len(space.shape) != 1:
            raise ValueError(
                f"EnsembleModel needs a flat Box {name} space, got {space}: flatten the observations "
                "(gymnasium.wrappers.FlattenObservation) or use a model of another kind"
            )
    if not 1 <= n_elites <= n_members:
        raise ValueError(f"Need 1 <= n_elites <= n_members, got n_elites={n_elites}, n_members={n_members}")
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")


def termination_rule(termination_fn: TerminationFn | None, env_id: str | None, env_kwargs: dict[str, Any]) -> TerminationFn:
    """
    :return: ``termination_fn``, or the built-in rule of ``env_id`` (:func:`observation_termination_fn`)
    :raises ValueError: when neither is there
    """
    if termination_fn is None:
        termination_fn = observation_termination_fn(env_id, env_kwargs) if env_id is not None else None
        if termination_fn is None:
            raise ValueError(
                f"No observation-space termination rule is known for env_id={env_id!r}: pass "
                "termination_fn(next_obs) -> (B,) bool (sb3_naf.dynamics.rewards.never_terminates for tasks "
                "whose episodes end only by time limit)"
            )
    return termination_fn


def reward_rule(
    reward_fn: ObservationRewardFn | str | None, env_id: str | None, env_kwargs: dict[str, Any]
) -> tuple[ObservationRewardFn | None, str | None]:
    """
    :return: the reward function (None: the learned reward) and its source: ``"known"`` (the env's, from
        :func:`~sb3_naf.dynamics.rewards.observation_reward_fn`), ``"custom"`` or None
    :raises ValueError: for a string other than ``"known"``, or ``"known"`` for an env without a known reward
    """
    if isinstance(reward_fn, str):
        if reward_fn != "known":
            raise ValueError(f"reward_fn must be a function, 'known' or None, got {reward_fn!r}")
        known = observation_reward_fn(env_id, env_kwargs or None) if env_id is not None else None
        if known is None:
            raise ValueError(
                f"No reward known as a function of observations for env_id={env_id!r} (sb3_naf.dynamics.rewards."
                "observation_reward_fn): pass reward_fn(obs, action, next_obs) -> (B,), or None for the learned one"
            )
        return known, "known"
    if reward_fn is not None:
        return reward_fn, "custom"
    return None, None


def env_arguments(env: gym.Env | VecEnv, kwargs: dict[str, Any]) -> dict[str, Any]:
    """
    :param env: a Gymnasium env or an SB3 VecEnv
    :param kwargs: the constructor's other arguments; unless ``termination_fn`` is among them, ``env_id`` and
        ``env_kwargs`` of the env's registered spec are set (where not given), for the built-in termination rule
    :return: ``kwargs``
    :raises ValueError: when the env's observation wrappers change its observation space and no ``termination_fn``
        is given (the rules read the registered env's observations)
    """
    spec, wrapped = registered_spec(env)
    if spec is not None and "termination_fn" not in kwargs:
        if wrapped:
            raise ValueError(
                f"{spec.id}'s observation space is changed by a wrapper, so its termination rule on raw "
                "observations does not apply: pass termination_fn(next_obs) -> (B,) bool"
            )
        kwargs.setdefault("env_id", spec.id)
        kwargs.setdefault("env_kwargs", dict(spec.kwargs))
    return kwargs
