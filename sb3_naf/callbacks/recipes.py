"""
Ready configurations: MBPO (Janner, Fu, Zhang, Levine, NeurIPS 2019, "When to Trust Your Model") on this package's
parts, so NAF + ImR can be compared with the public anchor of model-based acceleration that works (each default
MBPO's, its ``examples/config`` for the MuJoCo tasks, unless tagged otherwise), and NAF + ImR (the paper's
Algorithm 2) with a learned ensemble in the configuration that measured faster than plain NAF (:func:`naf_imagination`).
"""

from collections.abc import Callable
from typing import Any

import gymnasium as gym
from stable_baselines3 import SAC
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.vec_env import VecEnv

from sb3_naf.callbacks.imagination import ImaginationRolloutCallback
from sb3_naf.callbacks.imagination_checks import measures_disagreement
from sb3_naf.common.buffers import mbpo_schedule
from sb3_naf.dynamics.base import DynamicsModel
from sb3_naf.dynamics.ensemble import EnsembleModel
from sb3_naf.dynamics.rewards import observation_reward_fn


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


def naf_imagination(
    env: gym.Env | VecEnv | str,
    dynamics: str | DynamicsModel = "ensemble",
    rollout_length: int | None = None,
    updates_per_step: int = 1,
    tau: float | None = 0.005,
    max_disagreement: float | None = 0.05,
    known_reward: bool = True,
    ensemble_kwargs: dict[str, Any] | None = None,
    callback_kwargs: dict[str, Any] | None = None,
    algorithm: type[OffPolicyAlgorithm] | None = None,
    seed: int | None = None,
    **algorithm_kwargs: Any,
) -> tuple[OffPolicyAlgorithm, ImaginationRolloutCallback]:
    """
    NAF with imagination rollouts (the paper's Algorithm 2) and its callback: ``model, callback =
    naf_imagination("Reacher-v5"); model.learn(n, callback=callback)``. Every l real steps, l rollouts of l steps from
    the last 5 real episodes; per real step I updates on real and I * l on imagined minibatches.

    With ``dynamics="ensemble"`` (a robot's case: no simulator) the defaults are the measured configuration that
    reached plain NAF's threshold on all 3 seeds of Reacher-v5 in 0.52x its real episodes (240 against 460; no seed
    collapsed with its best and final policies re-evaluated: benchmarks/results/acceleration_reeval.md, row
    ``naf_imr_ensemble_known_mean_tau_l5_dis0.05``, 16k steps), where the paper's l = 10 with a sampled, unguarded
    ensemble fell below plain NAF: the elites' mean prediction, the env's known reward where its observations
    determine it, l = 5 (Algorithm 2's length on the paper's gripper and cheetah), each rollout cut before its first
    step where the elites disagree by more than ``max_disagreement``, and the target network's rate spread over each
    real step's updates (``tau``).

    :param env: the env (id, ``gym.Env`` or VecEnv)
    :param dynamics: ``"ensemble"`` (an :class:`~sb3_naf.dynamics.EnsembleModel` refitted on the real buffer every
        1000 steps), ``"true"`` (the simulator: :class:`~sb3_naf.dynamics.MujocoModel`) or a
        :class:`~sb3_naf.dynamics.DynamicsModel`
    :param rollout_length: l; None: 5 for a learned model [paper: 5 on gripper and cheetah; sb3_naf: measured, l = 3
        reached the threshold on 2 of 3 seeds], 10 for ``"true"`` [paper: 10 on reacher and canada2d]
    :param updates_per_step: I [paper: 5; sb3_naf: 1, the benchmarks' and SB3's one update per step]
    :param tau: the target rate per update without imagination, spread over the 1 + l updates of a real step
        (:func:`~sb3_naf.common.buffers.paper_schedule`); None: the algorithm's own ``tau`` after every update (the
        paper's form)
    :param max_disagreement: for a model with a ``disagreement`` (the ensemble): a rollout ends before its first step
        whose elites disagree by more than this, in units of the fitted targets' std [sb3_naf: 0.05, measured on
        Reacher-v5]; None: no cut. Ignored (None) for a model without ``disagreement`` (the simulator)
    :param known_reward: the ensemble's predicted steps take the env's reward on observations where the package knows
        it (:func:`~sb3_naf.dynamics.rewards.observation_reward_fn`), else its learned reward [MBPO: learned]
    :param ensemble_kwargs: more :class:`~sb3_naf.dynamics.EnsembleModel` arguments (``deterministic`` defaults to
        True here: the elites' mean [sb3_naf: measured]; MBPO samples a random elite)
    :param callback_kwargs: more :class:`~sb3_naf.callbacks.ImaginationRolloutCallback` arguments
    :param algorithm: the off-policy algorithm (default :class:`~sb3_naf.NAF`; TD3, SAC and DDPG work too)
    :param seed: the algorithm's seed (the callback and an unseeded ensemble derive theirs from it)
    :param algorithm_kwargs: more arguments of ``algorithm``
    :return: the algorithm and the callback
    """
    from sb3_naf.common.buffers import paper_schedule
    from sb3_naf.naf import NAF

    if isinstance(dynamics, str) and dynamics not in ("ensemble", "true"):
        raise ValueError(f"dynamics must be 'ensemble', 'true' or a DynamicsModel, got {dynamics!r}")
    length = rollout_length if rollout_length is not None else 10 if dynamics == "true" else 5
    model = (algorithm or NAF)(
        "MlpPolicy", env, seed=seed, **paper_schedule(updates_per_step, length, tau=tau), **algorithm_kwargs
    )
    train_env = model.get_env()
    assert train_env is not None
    model_arg: str | DynamicsModel = dynamics
    if dynamics == "ensemble":
        kwargs = {"deterministic": True, **(ensemble_kwargs or {})}
        spec = train_env.get_attr("spec")[0]
        if known_reward and "reward_fn" not in kwargs and spec is not None and observation_reward_fn(spec.id) is not None:
            kwargs["reward_fn"] = "known"
        model_arg = EnsembleModel.from_env(train_env, **kwargs)
    has_disagreement = measures_disagreement(model_arg)
    callback = ImaginationRolloutCallback(
        model_arg,
        rollout_length=length,
        n_rollouts=length,
        rollout_freq=length,
        **{"max_disagreement": max_disagreement if has_disagreement else None, **(callback_kwargs or {})},
    )
    return model, callback
