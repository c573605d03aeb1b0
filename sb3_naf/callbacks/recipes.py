"""
Published recipes as ready configurations: MBPO (Janner, Fu, Zhang, Levine, NeurIPS 2019, "When to Trust Your
Model") on this package's parts, so NAF + ImR can be compared with the public anchor of model-based acceleration that
works. Each default is MBPO's (its ``examples/config`` for the MuJoCo tasks) unless tagged otherwise.
"""

from collections.abc import Callable
from typing import Any

import gymnasium as gym
from stable_baselines3 import SAC
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.vec_env import VecEnv

from sb3_naf.callbacks.imagination import ImaginationRolloutCallback
from sb3_naf.common.buffers import mbpo_schedule
from sb3_naf.dynamics.ensemble import EnsembleModel


def mbpo_rollout_length(
    first_epoch: int = 20, last_epoch: int = 100, first_length: int = 1, last_length: int = 15, epoch_length: int = 1000
) -> Callable[[int], int]:
    """
    MBPO's rollout length schedule: ``first_length`` until epoch ``first_epoch``, then linear in the epoch to
    ``last_length`` at ``last_epoch``, then constant (MBPO's ``[a, b, x, y]``; Hopper: [20, 100, 1, 15]).

    :param first_epoch: a [MBPO Hopper: 20]
    :param last_epoch: b [MBPO Hopper: 100]
    :param first_length: x [MBPO: 1]
    :param last_length: y [MBPO Hopper: 15; InvertedPendulum: 1]
    :param epoch_length: env steps per epoch [MBPO: 1000]
    :return: num_timesteps -> rollout length
    """
    if first_length < 1 or last_length < 1:
        raise ValueError(f"rollout lengths must be >= 1, got {first_length}, {last_length}")
    if last_epoch <= first_epoch:
        raise ValueError(f"need first_epoch < last_epoch, got {first_epoch}, {last_epoch}")

    def length(num_timesteps: int) -> int:
        epoch = num_timesteps / epoch_length
        fraction = min(max((epoch - first_epoch) / (last_epoch - first_epoch), 0.0), 1.0)
        return int(first_length + fraction * (last_length - first_length))

    return length


#: MBPO's per-task settings (its examples/config/<task>.py), in :func:`mbpo`'s and SAC's argument names: the Gymnasium
#: task name (the env id without its version) -> keyword arguments. ``rollout_schedule`` [a, b, x, y] is given as
#: ``rollout_length``; ``n_initial_exploration_steps`` as ``learning_starts``; ``n_train_repeat`` as ``gradient_steps``.
MBPO_TASKS: dict[str, dict[str, Any]] = {
    # examples/config/inverted_pendulum.py: 80 epochs of 250 steps, rollout_schedule [1, 15, 1, 1], 10 updates per step
    "InvertedPendulum": {
        "rollout_length": 1,
        "gradient_steps": 10,
        "epoch_length": 250,
        "learning_starts": 500,
        "target_entropy": -0.05,
    },
    # examples/config/hopper.py: 125 epochs of 1000 steps, rollout_schedule [20, 100, 1, 15], 20 updates per step
    "Hopper": {
        "rollout_length": mbpo_rollout_length(20, 100, 1, 15),
        "gradient_steps": 20,
        "epoch_length": 1000,
        "learning_starts": 5000,
        "target_entropy": -1.0,
    },
}


def mbpo_task_kwargs(env_id: str) -> dict[str, Any]:
    """
    :param env_id: a Gymnasium id (``"InvertedPendulum-v5"``, ``"Hopper-v5"``)
    :return: MBPO's settings for the task (:data:`MBPO_TASKS`), to pass to :func:`mbpo`: ``mbpo(env_id,
        **mbpo_task_kwargs(env_id))``; ``{}`` for a task MBPO did not configure (the recipe's Hopper defaults)
    """
    return dict(MBPO_TASKS.get(env_id.split("/")[-1].split("-")[0], {}))


def mbpo(
    env: gym.Env | VecEnv | str,
    algorithm: type[OffPolicyAlgorithm] = SAC,
    rollout_length: int | Callable[[int], int] | None = None,
    n_rollouts: int = 400,
    real_ratio: float = 0.05,
    gradient_steps: int = 20,
    model_train_freq: int = 250,
    retain_epochs: int = 1,
    epoch_length: int = 1000,
    learning_starts: int = 5000,
    ensemble_kwargs: dict[str, Any] | None = None,
    seed: int | None = None,
    **algorithm_kwargs: Any,
) -> tuple[OffPolicyAlgorithm, ImaginationRolloutCallback]:
    """
    MBPO as an SB3 algorithm and its imagination callback: ``model, callback = mbpo("Hopper-v5"); model.learn(n,
    callback=callback)``. A probabilistic ensemble (:class:`~sb3_naf.dynamics.EnsembleModel`, 7 members, 5 elites,
    4 x 200) refitted on the real buffer every ``model_train_freq`` env steps; ``n_rollouts`` branched rollouts per env
    step from states of the real buffer's recent episodes, of a length that grows by :func:`mbpo_rollout_length`;
    every minibatch ``real_ratio`` real; ``gradient_steps`` policy updates per env step.

    Differences from MBPO's code: the rollouts start from the callback's recent episodes (``recent_episodes``), not
    from the whole real buffer; a rollout stops at its first predicted termination, as MBPO's does.

    :param env: the env (id, ``gym.Env`` or VecEnv)
    :param algorithm: the off-policy algorithm [MBPO: SAC; NAF, TD3 and DDPG work too]
    :param rollout_length: int or schedule of ``num_timesteps``; None: :func:`mbpo_rollout_length` (Hopper's)
    :param n_rollouts: rollouts per env step [MBPO: 100k every 250 steps = 400 per step]
    :param real_ratio: real rows per minibatch [MBPO: 0.05]
    :param gradient_steps: policy updates per env step [MBPO: 20 for Hopper]
    :param model_train_freq: env steps between ensemble refits [MBPO: 250]
    :param retain_epochs: epochs of rollouts the imagined store keeps [MBPO: 1 for Hopper]
    :param epoch_length: env steps per epoch, the unit of ``retain_epochs`` (the imagined store holds
        ``retain_epochs * epoch_length * n_rollouts * l`` rows) [MBPO: 1000; InvertedPendulum: 250]
    :param learning_starts: random steps before learning and imagination [MBPO: 5000 initial exploration steps]
    :param ensemble_kwargs: more :class:`~sb3_naf.dynamics.EnsembleModel` arguments (defaults: MBPO's)
    :param seed: the algorithm's seed (the callback and an unseeded ensemble derive theirs from it)
    :param algorithm_kwargs: more arguments of ``algorithm``
    :return: the algorithm and the callback
    """
    length = mbpo_rollout_length() if rollout_length is None else rollout_length
    longest = max(length(10**9), length(0)) if callable(length) else int(length)
    model = algorithm(
        "MlpPolicy",
        env,
        learning_starts=learning_starts,
        seed=seed,
        **mbpo_schedule(real_ratio, gradient_steps, imagined_buffer_size=retain_epochs * epoch_length * n_rollouts * longest),
        **algorithm_kwargs,
    )
    train_env = model.get_env()
    assert train_env is not None
    ensemble = EnsembleModel.from_env(train_env, **(ensemble_kwargs or {}))
    callback = ImaginationRolloutCallback(
        ensemble, rollout_length=length, n_rollouts=n_rollouts, rollout_freq=1, model_train_freq=model_train_freq
    )
    return model, callback
