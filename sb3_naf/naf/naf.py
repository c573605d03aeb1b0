"""Normalized Advantage Functions (Gu, Lillicrap, Sutskever, Levine, ICML 2016), Algorithm 1."""

import io
import pathlib
from collections.abc import Iterable
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import maybe_make_env
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.noise import ActionNoise, VectorizedActionNoise
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.torch_layers import FlattenExtractor
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import get_parameters_by_name
from torch.nn import functional as F

from sb3_naf.common import zoo_defaults
from sb3_naf.common.naf_math import advantage, mu_saturation_penalty, td_target
from sb3_naf.common.noise import PrecisionOUNoise
from sb3_naf.common.save_util import atomic_save, check_model_archive, describe_unloadable, is_not_a_zip_error
from sb3_naf.common.utils import derive_seed, polyak_update_
from sb3_naf.naf.literal import announce_default_budget, progress_bar_available, resolve_policy_and_env
from sb3_naf.naf.policies import CnnPolicy, MlpPolicy, MultiInputPolicy, NAFNetwork, NAFPolicy

SelfNAF = TypeVar("SelfNAF", bound="NAF")

LOSSES = ("mse", "huber")


class NonFiniteLossError(FloatingPointError):
    """Raised when the NAF loss becomes NaN or infinite, before the optimizer applies it."""


class NAF(OffPolicyAlgorithm):
    """
    Normalized Advantage Functions (NAF): continuous Q-learning with a quadratic advantage.

    Paper: https://arxiv.org/abs/1603.00748 (Gu et al., 2016), Algorithm 1. The Q-function is
    ``Q(x, u) = V(x) - 1/2 (u - mu(x))^T P(x) (u - mu(x))`` with ``P = L L^T``, so the greedy action is
    ``mu(x)`` and the target needs only ``V'``: ``y = r + gamma (1 - terminated) V'(x')``.

    Where a default comes from is given as [paper] (the paper states the value), [TD3] (SB3's TD3 default,
    used where the paper is silent) or [sb3_naf] (our choice, with the reason).

    Two ways to build it: SB3's ``NAF("MlpPolicy", env, ...)`` (or a policy class instead of the name), and the literal
    ``NAF("Reacher-v5").learn()``. A lone env as first argument (a registered Gymnasium env id that is not one of
    :attr:`policy_aliases`, a ``gym.Env`` or a ``VecEnv``) means ``MlpPolicy`` on that env (``MultiInputPolicy`` if
    its observation space is a Dict); ``learn()`` without ``total_timesteps`` trains for
    :meth:`default_total_timesteps`, and the literal form shows a progress bar by default when tqdm and rich are
    installed. An unknown name, a policy name without an env, two envs or swapped arguments raise ``ValueError``.

    :param policy: the policy model to use (``"MlpPolicy"``, ``"CnnPolicy"``, ``"MultiInputPolicy"`` or a
        :class:`sb3_naf.NAFPolicy` subclass), or the env alone (env id, ``gym.Env`` or ``VecEnv``, with ``env=None``)
        for ``MlpPolicy`` (Dict observations: ``MultiInputPolicy``) on that env
    :param env: the environment to learn from (if registered in Gym, can be str); ``None`` when ``policy`` is the env
        (and in :meth:`load`, which sets the env later)
    :param learning_rate: Adam learning rate, can be a function of the current progress remaining (from 1 to 0).
        Default 1e-3 [paper: chosen from {1e-4, 1e-3, 1e-2}, 1e-3 in the true-model runs; also TD3's]
    :param buffer_size: size of the replay buffer [TD3: 1e6]
    :param learning_starts: how many steps of the model to collect transitions for before learning starts [TD3: 100]
    :param batch_size: minibatch size for each gradient update [TD3: 256]
    :param tau: the soft update coefficient ("Polyak update", between 0 and 1) [TD3: 0.005]
    :param gamma: the discount factor [TD3: 0.99]
    :param train_freq: update the model every ``train_freq`` steps. Alternatively pass a tuple of frequency
        and unit like ``(5, "step")`` or ``(2, "episode")`` [paper and TD3: every step]
    :param gradient_steps: how many gradient steps to do after each rollout (see ``train_freq``);
        ``-1`` means as many as env steps in the rollout [paper: I = 5 updates per env step]
    :param action_noise: the action noise type (None by default, as in SB3's TD3/DDPG); this can help
        for hard exploration problems. Cf common.noise for the different action noise types
    :param replay_buffer_class: replay buffer class to use (for instance ``HerReplayBuffer``).
        If ``None``, it will be automatically selected
    :param replay_buffer_kwargs: keyword arguments to pass to the replay buffer on creation
    :param optimize_memory_usage: enable a memory efficient variant of the replay buffer
        at a cost of more complexity. See https://github.com/DLR-RM/stable-baselines3/issues/37#issuecomment-637501195
    :param n_steps: when ``n_steps > 1``, uses n-step returns (SB3's ``NStepReplayBuffer``), with
        ``gamma ** k`` discounts and early termination handled by the buffer [TD3: 1]
    :param loss: ``"mse"`` [paper: squared error] or ``"huber"`` (smooth L1, more robust to reward outliers)
    :param huber_delta: threshold of the Huber loss (only with ``loss="huber"``)
    :param max_grad_norm: clip the gradient norm to this value; ``None`` disables clipping [TD3: none]
    :param mu_penalty_coef: weight of the penalty on the pre-tanh activation ``z`` (``B x m``) of ``mu``; the loss
        gets ``mu_penalty_coef * mean over the batch of sum_i relu(|z_i| - threshold)^2``. Remedy for the saturation
        failure of tanh-bounded means: once ``|z|`` is large, no gradient reaches ``mu`` and it stays at the bound.
        A sum over the ``m`` action dimensions, not a mean: each saturated dimension gets the same restoring
        gradient whatever ``m`` (a mean would weaken it ``1/m``, 6x on Swimmer6, 8x on Ant). ``0`` disables it
        [sb3_naf: 0.1]
    :param mu_penalty_threshold: ``|z|`` where the penalty starts; ``tanh(3) = 0.995`` so bang-bang
        actions stay reachable [sb3_naf: 3.0]
    :param stats_window_size: window size for the rollout logging, specifying the number of episodes to average
        the reported success rate, mean episode length, and mean reward over
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param policy_kwargs: additional arguments to be passed to the policy on creation, see
        :class:`sb3_naf.NAFPolicy` (``net_arch`` [paper: 2 x 200 ReLU; sb3_naf: one such tower each for V, mu
        and L, more stable than a shared trunk on Reacher-v5], ``batch_norm`` [paper: tuned
        per task; off by default], ``activation_fn``, ``features_extractor_class``, ``optimizer_class``, ...)
    :param verbose: verbosity level: 0 for no output, 1 for info messages (such as device or wrappers used), 2 for
        debug messages
    :param seed: seed for the pseudo random generators
    :param device: device (cpu, cuda, ...) on which the code should be run.
        Setting it to auto, the code will be run on the GPU if possible.
    :param _init_setup_model: whether or not to build the network at the creation of the instance
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": MlpPolicy,
        "CnnPolicy": CnnPolicy,
        "MultiInputPolicy": MultiInputPolicy,
    }
    policy: NAFPolicy
    naf_net: NAFNetwork
    naf_net_target: NAFNetwork

    def __init__(
        self,
        policy: str | type[NAFPolicy] | GymEnv,
        env: GymEnv | str | None = None,
        learning_rate: float | Schedule = 1e-3,
        buffer_size: int = 1_000_000,
        learning_starts: int = 100,
        batch_size: int = 256,
        tau: float = 0.005,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 5,
        action_noise: ActionNoise | None = None,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        n_steps: int = 1,
        loss: str = "mse",
        huber_delta: float = 1.0,
        max_grad_norm: float | None = None,
        mu_penalty_coef: float = 0.1,
        mu_penalty_threshold: float = 3.0,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        policy_spec, train_env, literal_form = resolve_policy_and_env(
            self.policy_aliases, policy, env, verbose, _init_setup_model
        )
        #: Built as ``NAF(env)``: then ``learn()`` shows a progress bar unless told otherwise (saved with the model).
        self.literal_form = literal_form
        # Check the action space before SB3's own (bare) assertions run in BaseAlgorithm.__init__.
        if train_env is not None:
            train_env = maybe_make_env(train_env, verbose)
            self._check_action_space(train_env.action_space)
        super().__init__(
            policy_spec,
            train_env,  # type: ignore[arg-type]  # None only from load(), as in SB3's own algorithms
            learning_rate,
            buffer_size,
            learning_starts,
            batch_size,
            tau,
            gamma,
            train_freq,
            gradient_steps,
            action_noise=action_noise,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=optimize_memory_usage,
            n_steps=n_steps,
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            seed=seed,
            sde_support=False,
            # Checked above and in `_setup_model` (also run by `load`), with messages that say what to use instead.
            supported_action_spaces=None,
            support_multi_env=True,
        )
        self._check_arguments(loss, tau, max_grad_norm, mu_penalty_coef)
        self.loss = loss
        self.huber_delta = huber_delta
        self.max_grad_norm = max_grad_norm
        self.mu_penalty_coef = mu_penalty_coef
        self.mu_penalty_threshold = mu_penalty_threshold
        #: While set, this SB3-style policy (``predict(obs, state, episode_start, deterministic)`` -> env-unit actions
        #: of shape (n_envs, m)) acts instead of ``mu + noise`` and NAF learns off-policy from its episodes: the hook
        #: behind ``MPCEpisodeCallback(mpc_fraction=1)`` (MPC-1). Not saved. One with a true ``transient`` attribute
        #: (the callback's) lasts one ``learn()`` call: the next call drops it, even after an aborted run.
        self.behavior_policy: Any = None

        if _init_setup_model:
            self._setup_model()

    @staticmethod
    def _check_arguments(loss: str, tau: float, max_grad_norm: float | None, mu_penalty_coef: float) -> None:
        """
        Check the loss and update arguments of :class:`NAF` (in this order).

        :raises ValueError: for an unknown ``loss``, ``tau`` outside [0, 1], ``max_grad_norm <= 0`` or a negative
            ``mu_penalty_coef``
        """
        if loss not in LOSSES:
            raise ValueError(f"Unknown loss {loss!r}: NAF supports {LOSSES}")
        if not 0.0 <= tau <= 1.0:
            raise ValueError(f"tau must be in [0, 1], got {tau}")
        if max_grad_norm is not None and max_grad_norm <= 0:
            raise ValueError(f"max_grad_norm must be positive or None, got {max_grad_norm}")
        if mu_penalty_coef < 0:
            raise ValueError(f"mu_penalty_coef must be >= 0, got {mu_penalty_coef}")

    @staticmethod
    def _check_action_space(action_space: spaces.Space) -> None:
        if not isinstance(action_space, spaces.Box):
            raise ValueError(
                f"NAF needs a continuous (gymnasium.spaces.Box) action space, got {action_space}. "
                "Its greedy action is the mean of a quadratic advantage, which has no meaning for discrete actions: "
                "use DQN (Discrete) or PPO/A2C (Discrete, MultiDiscrete, MultiBinary) instead."
            )
        if not (np.all(np.isfinite(action_space.low)) and np.all(np.isfinite(action_space.high))):
            raise ValueError(
                f"NAF needs finite action bounds, got low={action_space.low}, high={action_space.high}. "
                "mu(x) is tanh-bounded and rescaled to [low, high]; wrap the env with "
                "gymnasium.wrappers.ClipAction or RescaleAction to give it finite bounds."
            )

    def _setup_model(self) -> None:
        self._check_action_space(self.action_space)
        if not (isinstance(self.policy_class, type) and issubclass(self.policy_class, NAFPolicy)):
            raise ValueError(
                f"NAF needs a NAFPolicy (MlpPolicy, CnnPolicy, MultiInputPolicy or a subclass), got {self.policy_class}. "
                "Was this model saved by another algorithm?"
            )
        super()._setup_model()
        if isinstance(self.observation_space, spaces.Dict) and isinstance(
            self.policy.naf_net.features_extractor, FlattenExtractor
        ):
            raise ValueError(
                "Dict observation spaces need `MultiInputPolicy` (or a features extractor for dicts), not MlpPolicy"
            )
        self._create_aliases()
        # Batch-norm running statistics are buffers, not parameters: copy them explicitly (earlier NAF code did not).
        self.batch_norm_stats = get_parameters_by_name(self.naf_net, ["running_"])
        self.batch_norm_stats_target = get_parameters_by_name(self.naf_net_target, ["running_"])
        self._params = list(self.naf_net.parameters())
        self._target_params = list(self.naf_net_target.parameters())

    def _create_aliases(self) -> None:
        self.naf_net = self.policy.naf_net
        self.naf_net_target = self.policy.naf_net_target

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> tuple[int, BaseCallback]:
        # SB3 trap: a VectorizedActionNoise saved with n envs breaks `learn()` after loading with m != n envs.
        assert self.env is not None, "You must set the environment before calling learn()"
        if isinstance(self.action_noise, VectorizedActionNoise) and self.action_noise.n_envs != self.env.num_envs:
            self.action_noise = VectorizedActionNoise(self.action_noise.base_noise, self.env.num_envs)
        if getattr(self.behavior_policy, "transient", False):
            self.behavior_policy = None  # installed by a callback of an earlier learn() that did not end normally
        result = super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)
        self._seed_precision_noises()
        return result

    @staticmethod
    def _precision_noises(action_noise: ActionNoise | None) -> list[PrecisionOUNoise]:
        """The per-env PrecisionOUNoise objects of ``action_noise`` (empty for any other noise)."""
        if isinstance(action_noise, PrecisionOUNoise):
            return [action_noise]
        if isinstance(action_noise, VectorizedActionNoise):
            noises = action_noise.noises
            if noises and all(isinstance(noise, PrecisionOUNoise) for noise in noises):
                return noises  # type: ignore[return-value]
        return []

    def _seed_precision_noises(self) -> None:
        """
        Give each env's PrecisionOUNoise its own generator, derived from the model's seed.

        SB3's VectorizedActionNoise deep-copies one noise per env, generator state included: unseeded, every env
        would draw the same noise. Re-seeds only when the noise objects changed (first learn, re-wrap after a
        load with another number of envs), keyed by the seed, the step count and the env index. A noise the user
        seeded (``PrecisionOUNoise(seed=s)``) keeps its stream in the first env, and env i > 0 gets the stream
        (s, i); re-seeding it from the model's seed (or from OS entropy when the model has none) would silently
        discard the user's choice.
        """
        noises = self._precision_noises(self.action_noise)
        ids = [id(noise) for noise in noises]
        if ids == getattr(self, "_seeded_noise_ids", None):
            return
        for env_idx, noise in enumerate(noises):
            user_seed = getattr(noise, "user_seed", None)  # absent in noises pickled before it existed
            if user_seed is not None:
                if env_idx > 0:
                    noise.seed(derive_seed(user_seed, env_idx))
            else:
                entropy = None if self.seed is None else [self.seed, self.num_timesteps, env_idx]
                noise.seed(np.random.SeedSequence(entropy).generate_state(1)[0])  # type: ignore[arg-type]
        self._seeded_noise_ids = ids

    def _sample_action(
        self,
        learning_starts: int,
        action_noise: ActionNoise | None = None,
        n_envs: int = 1,
    ) -> tuple[np.ndarray, np.ndarray]:
        """
        Exploratory action ``mu(x) + noise`` computed directly in the scaled ``[-1, 1]`` space.

        SB3's version unscales ``predict()``'s output and scales it back; this one goes straight from ``mu``.

        :param learning_starts: number of steps of uniform random actions before the policy acts
        :param action_noise: noise added to ``mu`` in the scaled space
        :param n_envs: number of environments
        :return: the action for the env (in its bounds) and the scaled action stored in the buffer
        """
        if self.behavior_policy is not None:
            return self._behavior_action(n_envs)
        action_shape = tuple(self.action_space.shape)  # type: ignore[arg-type]
        precision_noises = self._precision_noises(action_noise)
        warmup = self.num_timesteps < learning_starts
        if warmup:
            # SB3's warm-up (uniform actions, then the noise below), with the noise laid out as for mu's actions
            scaled_action = self.policy.scale_action(np.array([self.action_space.sample() for _ in range(n_envs)]))
        else:
            assert self._last_obs is not None, "self._last_obs was not set"
            self.policy.set_training_mode(False)
            obs_tensor, _ = self.policy.obs_to_tensor(self._last_obs)
            with th.no_grad():
                if any(noise.precision_active for noise in precision_noises):
                    # NAF-P (appendix 1.2): mu and L of every env's current observation in one batched forward pass
                    out = self.naf_net(obs_tensor)
                    mu, chol = out.mu, out.chol.cpu().numpy()
                    if len(chol) != len(precision_noises):
                        raise ValueError(f"{len(precision_noises)} PrecisionOUNoise objects for {len(chol)} envs")
                    for noise, env_chol in zip(precision_noises, chol, strict=True):
                        noise.set_precision(cholesky=env_chol)
                else:
                    mu = self.naf_net.mu(obs_tensor)
            # mu is n_envs x n (flat, n = all entries of the action); the env and scale_action need the space's shape
            scaled_action = mu.cpu().numpy().reshape((-1, *action_shape))
        if action_noise is not None:
            noise_sample = np.asarray(action_noise())
            if noise_sample.size in (scaled_action.size, scaled_action[0].size):
                # A noise of the flat action (n entries: PrecisionOUNoise, whose precisions are n x n) or of the env's
                # shape, one for all envs or one per env (VectorizedActionNoise): laid out like the (n_envs, *shape)
                # action. Any other noise (a scalar) is broadcast, as SB3 does.
                noise_sample = noise_sample.reshape((-1, *action_shape))
            try:
                scaled_action = np.clip(scaled_action + noise_sample, -1, 1)
            except ValueError as error:
                raise ValueError(
                    f"action_noise() returned shape {noise_sample.shape}; with {len(scaled_action)} env(s) and actions of "
                    f"shape {action_shape} it needs {scaled_action[0].size} entries (or that many per env, or a scalar)"
                ) from error
        if precision_noises and not warmup:
            self._log_exploration(precision_noises)
        return self.policy.unscale_action(scaled_action), scaled_action

    def _behavior_action(self, n_envs: int) -> tuple[np.ndarray, np.ndarray]:
        """
        The action of :attr:`behavior_policy` for the current observations, in place of ``mu + noise`` (also before
        ``learning_starts``: its episodes are the data). It sees the original observations when a VecNormalize is
        used, as it acts in the env's own units.

        :return: the action for the env, (n_envs, m), clipped to its bounds, and the scaled action stored in the
            buffer, (n_envs, m) in [-1, 1]
        """
        obs = self._last_original_obs if self._vec_normalize_env is not None else self._last_obs
        assert obs is not None, "self._last_obs was not set"
        # deterministic=False as in SB3's _sample_action: a behaviour policy explores if it can (MPC's Eq. (2) noise).
        actions, _ = self.behavior_policy.predict(obs, deterministic=False)
        action_shape = tuple(self.action_space.shape)  # type: ignore[arg-type]
        actions = np.asarray(actions, dtype=np.float32).reshape((n_envs, *action_shape))
        if not np.all(np.isfinite(actions)):
            raise ValueError(f"behavior_policy returned a non-finite action: {actions}")
        # SB3's storage: the action taken, scaled to [-1, 1] (out-of-bounds actions are clipped, as the env would).
        scaled_action = np.clip(self.policy.scale_action(actions), -1.0, 1.0)
        return self.policy.unscale_action(scaled_action), scaled_action

    def _log_exploration(self, noises: list[PrecisionOUNoise]) -> None:
        """``exploration/*`` diagnostics of NAF-P noise, averaged over envs (written at the next log dump)."""
        scales = [noise.scale for noise in noises if noise.scale is not None]
        self.logger.record("exploration/noise_std", float(np.mean([noise.last_innovation_std for noise in noises])))
        self.logger.record("exploration/precision_active", float(np.mean([noise.precision_used for noise in noises])))
        self.logger.record("exploration/fallbacks", int(sum(noise.n_fallbacks for noise in noises)))
        if scales:
            self.logger.record("exploration/scale", float(np.mean(scales)))

    def train(self, gradient_steps: int, batch_size: int = 256) -> None:
        """
        Algorithm 1's inner loop: ``gradient_steps`` times, sample a minibatch, regress ``Q(x, u)`` onto
        ``y = r + gamma_eff (1 - terminated) V'(x')`` and soft-update the target network.

        :param gradient_steps: number of gradient steps
        :param batch_size: minibatch size
        """
        # Switch to train mode (this affects batch norm / dropout)
        self.policy.set_training_mode(True)
        optimizer = self.policy.optimizer
        self._update_learning_rate(optimizer)
        params, target_params = self._params, self._target_params

        losses = th.zeros((), device=self.device)
        for _ in range(gradient_steps):
            replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
            # n-step buffers return gamma ** k per sample (k < n when the episode ended early)
            discounts = replay_data.discounts if replay_data.discounts is not None else self.gamma

            with th.no_grad():
                next_values = self.naf_net_target.value(replay_data.next_observations)
                # `dones` is terminated-only: SB3 masks time-limit truncations (they bootstrap from V').
                target_q = td_target(replay_data.rewards, replay_data.dones, discounts, next_values)

            out = self.naf_net(replay_data.observations)
            adv = advantage(replay_data.actions, out.mu, out.chol)
            current_q = out.value + adv
            if self.loss == "mse":
                q_loss = F.mse_loss(current_q, target_q)
            else:
                q_loss = F.huber_loss(current_q, target_q, delta=self.huber_delta)
            penalty = mu_saturation_penalty(out.mu_preact, self.mu_penalty_threshold)
            loss = q_loss + self.mu_penalty_coef * penalty
            self._check_finite(loss, target_q)

            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if self.max_grad_norm is not None:
                th.nn.utils.clip_grad_norm_(params, self.max_grad_norm)
            optimizer.step()

            # Soft target update after every gradient step (Algorithm 1)
            polyak_update_(params, target_params, self.tau)
            # Batch-norm running statistics are copied, not averaged (SB3 GH #996; earlier NAF code forgot them)
            polyak_update_(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)
            losses += loss.detach()

        self._n_updates += gradient_steps
        if gradient_steps == 0:
            return
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/loss", losses.item() / gradient_steps)
        # Diagnostics of the last minibatch (one read per train() call keeps the update loop free of syncs)
        with th.no_grad():
            log_det = 2.0 * th.log(th.diagonal(out.chol, dim1=-2, dim2=-1)).sum(dim=1).mean()
            diagnostics = th.stack(
                [q_loss, penalty, out.value.mean(), adv.mean(), log_det, (out.mu.abs() > 0.99).float().mean()]
            ).tolist()
        for key, value in zip(
            ("q_loss", "mu_penalty", "value_mean", "advantage_mean", "log_det_precision", "mu_saturation"),
            diagnostics,
            strict=True,
        ):
            self.logger.record(f"naf/{key}", value)

    def _check_finite(self, loss: th.Tensor, target_q: th.Tensor) -> None:
        """Fail loudly instead of applying a NaN/inf update (keras-rl #28, coach #357 trained on garbage)."""
        if bool(th.isfinite(loss)):
            return
        where = "the Bellman target (rewards or V' of the target network)" if not bool(th.isfinite(target_q).all()) else "Q"
        raise NonFiniteLossError(
            f"NAF loss is {loss.item()} after {self._n_updates} updates (non-finite values in {where}). "
            "Likely causes: a learning rate that is too high, unscaled rewards or observations (try VecNormalize), "
            "NaN/inf in the env's observations or rewards, or a too wide `log_diag_bounds`. "
            "Remedies: lower learning_rate, set max_grad_norm (e.g. 10), loss='huber'."
        )

    def default_total_timesteps(self) -> int:
        """
        What :meth:`learn` trains for without ``total_timesteps``: the env's ``n_timesteps`` in
        ``zoo_configs/naf.yml`` (Pendulum-v1: 10k, Reacher-v5: 30k; packaged as
        :mod:`sb3_naf.common.zoo_defaults`), looked up by the id of the env's Gymnasium spec, else
        :data:`~sb3_naf.common.zoo_defaults.FALLBACK_TOTAL_TIMESTEPS` (100k; also for envs without a spec).

        :return: number of env steps
        """
        assert self.env is not None, "You must set the environment before calling learn()"
        spec = self.env.get_attr("spec", indices=[0])[0]
        return zoo_defaults.default_total_timesteps(spec.id if spec is not None else None)

    def learn(
        self: SelfNAF,
        total_timesteps: int | None = None,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "NAF",
        reset_num_timesteps: bool = True,
        progress_bar: bool | None = None,
    ) -> SelfNAF:
        """
        Train for ``total_timesteps`` env steps (counted over all envs), as SB3's ``learn``.

        :param total_timesteps: number of env steps to train for; ``None``: :meth:`default_total_timesteps`
        :param callback: callback(s) called at every step with the state of the algorithm
        :param log_interval: log every ``log_interval`` episodes
        :param tb_log_name: name of the run for TensorBoard logging
        :param reset_num_timesteps: whether or not to reset the current timestep number (used in logging)
        :param progress_bar: display a progress bar using tqdm and rich; ``None``: shown when the model was built in
            the literal form ``NAF(env)`` and both packages are installed, not shown otherwise
        :return: the trained model
        """
        if total_timesteps is None:
            total_timesteps = self.default_total_timesteps()
            if self.verbose >= 1 or self.literal_form:
                announce_default_budget(self, total_timesteps)
        if progress_bar is None:
            progress_bar = self.literal_form and progress_bar_available()
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    def save(
        self,
        path: str | pathlib.Path | io.BufferedIOBase,
        exclude: Iterable[str] | None = None,
        include: Iterable[str] | None = None,
    ) -> None:
        """
        Save the model like SB3 (a zip file, ``.zip`` appended when the path has no suffix), atomically: see
        :func:`sb3_naf.common.save_util.atomic_save` (a failed save leaves an existing file at ``path`` intact).

        :param path: path to the file, or a file-like object (written directly)
        :param exclude: names of parameters that should be excluded in addition to the default ones
        :param include: names of parameters that might be excluded but should be included anyway
        """
        if isinstance(path, io.BufferedIOBase):
            super().save(path, exclude=exclude, include=include)
            return
        atomic_save(path, lambda archive: super(NAF, self).save(archive, exclude=exclude, include=include))

    @classmethod
    def load(  # type: ignore[override]
        cls: type[SelfNAF],
        path: str | pathlib.Path | io.BufferedIOBase,
        env: GymEnv | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        **kwargs: Any,
    ) -> SelfNAF:
        """
        Load a model saved with :meth:`save`, as SB3's ``load``; a file that is not a model archive (empty,
        truncated, a replay buffer pickle) raises a ``ValueError`` that says which and what to do.

        :param path: path to the file (``.zip`` may be left out), or a file-like object
        :param env: the env to run the loaded model on (checked against the saved spaces); ``None`` to set it later
        :param device: device on which the model is loaded
        :param custom_objects: objects to replace on load, as in SB3 (e.g. ``{"learning_rate": 0.0}``)
        :param print_system_info: whether to print the system info of the saved model and of this machine
        :param force_reset: reset the env before the next ``learn`` (SB3's default, avoids unexpected behaviour)
        :param kwargs: attributes to set on the model after loading
        :return: the loaded model
        """
        check_model_archive(path, cls.__name__)
        try:
            return super().load(  # type: ignore[return-value]
                path,
                env=env,
                device=device,
                custom_objects=custom_objects,
                print_system_info=print_system_info,
                force_reset=force_reset,
                **kwargs,
            )
        except ValueError as error:
            if is_not_a_zip_error(error):
                raise ValueError(describe_unloadable(path, cls.__name__)) from error
            raise

    def _excluded_save_params(self) -> list[str]:
        return [
            *super()._excluded_save_params(),
            "naf_net",
            "naf_net_target",
            "batch_norm_stats",
            "batch_norm_stats_target",
            "_params",
            "_target_params",
            "_seeded_noise_ids",
            "behavior_policy",
        ]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts = ["policy", "policy.optimizer"]
        return state_dicts, []
