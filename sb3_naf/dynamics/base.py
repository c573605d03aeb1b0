"""
The one dynamics-model interface every model-based part uses (iLQG, MPC, the MPC-x callback, imagination rollouts,
and the learned models: the NN ensemble and the time-varying linear-Gaussian models): batched steps, closed-loop imagined
rollouts from recorded starts, a linearisation along a trajectory, and the quadratic expansion of the reward along
it. States are in the model's own representation (for :class:`~sb3_naf.dynamics.MujocoModel` the MuJoCo state
vector), actions in the env's units (the action-space bounds, not SB3's scaled [-1, 1]).
"""

from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np


class StepResult(NamedTuple):
    """One batched model step."""

    #: (B, state_dim)
    next_states: np.ndarray
    #: (B,) r(x_t, u_t, x_{t+1})
    rewards: np.ndarray
    #: (B,) bool
    terminated: np.ndarray


class RewardExpansion(NamedTuple):
    """
    Quadratic expansion of the per-step reward r_t(x, u) = r(x, u, f(x, u)) around (x_t, u_t), for t = 0..T-1:
    r_t(x_t + dx, u_t + du) ~ r + rx dx + ru du + 1/2 dx^T rxx dx + 1/2 du^T ruu du + du^T rux dx.
    """

    #: (T,)
    r: np.ndarray
    #: (T, n), n = the model's tangent_dim
    rx: np.ndarray
    #: (T, m)
    ru: np.ndarray
    #: (T, n, n)
    rxx: np.ndarray
    #: (T, m, m)
    ruu: np.ndarray
    #: (T, m, n)
    rux: np.ndarray


class ImaginationStarts(NamedTuple):
    """
    Start points of ``m`` imagination rollouts, as recorded from real transitions (the paper's B_old).

    Every model gets the observations and their time index; a model of the simulator (``records_simulator_state``)
    also gets what :meth:`DynamicsModel.record_state` recorded at that step and at the step before, with the action
    taken in between, so it can put private simulator data into exactly the real env's condition.
    """

    #: (m, *obs_shape) the real (wrapped) env's observations, as SB3 stores them
    observations: np.ndarray
    #: (m,) step index of each observation in its episode (0 after a reset): time-varying models need it
    time_steps: np.ndarray
    #: (m, record_dim) ``record_state`` after the step that produced the observation (None: the model records none)
    records: np.ndarray | None = None
    #: (m, record_dim) ``record_state`` before that step (rows of reset starts are unused)
    previous_records: np.ndarray | None = None
    #: (m, action_dim) the action of that step in the wrapped env's units (rows of reset starts are unused)
    previous_actions: np.ndarray | None = None
    #: (m,) True where the observation is the first of an episode (it came from a reset, not a step)
    is_reset: np.ndarray | None = None
    #: (m, l + 1, *obs_shape) the real observations x_t .. x_{t+l} of each start's episode from the start on (row 0
    #: is the start), NaN past what was recorded (the episode's end, or steps not taken yet); only for a model with
    #: ``uses_reference_trajectory`` (None otherwise)
    reference_observations: np.ndarray | None = None
    #: (m, l, action_dim) the real actions u_t .. u_{t+l-1} taken from those observations (wrapped env's units), NaN
    #: past what was recorded
    reference_actions: np.ndarray | None = None


class ImaginedRollouts(NamedTuple):
    """
    ``m`` closed-loop rollouts of ``l`` steps; step ``t`` of rollout ``i`` is valid where ``valid[i, t]`` (a rollout
    stops after its first termination).
    """

    #: (m, l, *obs_shape)
    observations: np.ndarray
    #: (m, l, action_dim) in the wrapped env's units
    actions: np.ndarray
    #: (m, l)
    rewards: np.ndarray
    #: (m, l, *obs_shape)
    next_observations: np.ndarray
    #: (m, l) bool
    terminated: np.ndarray
    #: (m, l) bool
    valid: np.ndarray


#: (obs (B, *obs_shape), rollout indices (B,) into the m starts) -> actions (B, action_dim) in the wrapped env's
#: units: the behaviour policy of the rollouts still running (the indices keep each rollout's own noise process)
RolloutPolicy = Callable[[np.ndarray, np.ndarray], np.ndarray]


class DynamicsModel(ABC):
    """
    x_{t+1} = f(x_t, u_t) with reward r(x_t, u_t, x_{t+1}) and termination flags, batched over a leading dimension.

    Subclasses set :attr:`state_dim`, :attr:`action_dim`, :attr:`action_low`, :attr:`action_high` and implement
    :meth:`step`, :meth:`linearize` and :meth:`reward_expansion`.

    Jacobians and reward derivatives are taken in *tangent coordinates* of size :attr:`tangent_dim`, and deviations
    from a nominal trajectory are :meth:`state_difference` (x - x_hat): for a vector state both are the plain
    coordinates (the default); a MuJoCo state with free joints or quaternions differs (a quaternion has four
    coordinates and three directions).
    """

    state_dim: int
    #: size of a state deviation (set it to state_dim for plain vector states)
    tangent_dim: int
    action_dim: int
    #: (action_dim,) action bounds in env units
    action_low: np.ndarray
    action_high: np.ndarray

    def state_difference(self, states: np.ndarray, reference: np.ndarray) -> np.ndarray:
        """
        Deviation of states from reference states in tangent coordinates.

        :param states: (B, state_dim)
        :param reference: (B, state_dim) or (state_dim,)
        :return: (B, tangent_dim)
        """
        return states - reference

    @abstractmethod
    def step(self, states: np.ndarray, actions: np.ndarray) -> StepResult:
        """
        :param states: (B, state_dim)
        :param actions: (B, action_dim), env units
        """

    def transition(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """
        Next states only (closed-loop rollouts step state by state and need the rewards only at the end).

        :param states: (B, state_dim)
        :param actions: (B, action_dim)
        :return: (B, state_dim)
        """
        return self.step(states, actions).next_states

    def reward(self, states: np.ndarray, actions: np.ndarray, next_states: np.ndarray) -> np.ndarray:
        """
        r(x_t, u_t, x_{t+1}) for transitions already simulated. The default steps the model again (correct for any
        model whose step is deterministic); models with a state-space reward override it with one batched call.

        :param states: (B, state_dim)
        :param actions: (B, action_dim)
        :param next_states: (B, state_dim)
        :return: (B,)
        """
        return self.step(states, actions).rewards

    def rollout(self, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """
        Open-loop rollouts (models with a faster batched path override this).

        :param states: (B, state_dim) initial states
        :param actions: (B, T, action_dim)
        :return: states (B, T + 1, state_dim), rewards (B, T), terminated (B, T)
        """
        batch, horizon = actions.shape[:2]
        out = np.empty((batch, horizon + 1, self.state_dim))
        rewards = np.empty((batch, horizon))
        terminated = np.zeros((batch, horizon), dtype=bool)
        out[:, 0] = states
        for t in range(horizon):
            result = self.step(out[:, t], actions[:, t])
            out[:, t + 1], rewards[:, t], terminated[:, t] = result
        return out, rewards, terminated

    @abstractmethod
    def linearize(self, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """
        Jacobians of the step along a trajectory: A_t = d x_{t+1} / d x_t, B_t = d x_{t+1} / d u_t.

        :param states: (T, state_dim) x_0..x_{T-1}
        :param actions: (T, action_dim)
        :return: A (T, tangent_dim, tangent_dim), B (T, tangent_dim, action_dim)
        """

    @abstractmethod
    def reward_expansion(self, states: np.ndarray, actions: np.ndarray) -> RewardExpansion:
        """
        Quadratic expansion of r_t(x, u) = r(x, u, f(x, u)) along a trajectory.

        :param states: (T, state_dim)
        :param actions: (T, action_dim)
        """

    #: whether imagination records simulator states for this model (:meth:`record_state`); False: observations are
    #: its states (models learned on observations)
    records_simulator_state: bool = False

    @property
    def uses_reference_trajectory(self) -> bool:
        """Whether :meth:`imagine` needs each start's recorded continuation (``ImaginationStarts.reference_*``): a
        model that predicts deviations from the real trajectory (``TVLGModel(anchored_imagination=True)``)."""
        return False

    def record_state(self, env: Any) -> np.ndarray:
        """
        What to record of a real env after each step so that :meth:`imagine` can start from there (models with
        ``records_simulator_state``).

        :param env: one env of the training VecEnv (in-process)
        :return: (record_dim,)
        """
        raise NotImplementedError(f"{type(self).__name__} imagines from observations and records no simulator state")

    def imagine(self, starts: ImaginationStarts, policy: RolloutPolicy, length: int) -> ImaginedRollouts:
        """
        Closed-loop rollouts of ``length`` steps under ``policy`` from each start (imagination, Algorithm 2). This
        default treats observations as states (a model learned on observations): ``step`` from the observations,
        stopping a rollout at its first predicted termination.

        :param starts: ``m`` start points
        :param policy: the behaviour policy, (obs, rollout indices) -> actions in the env's units
        :param length: l, the rollout length
        :return: the rollouts, arrays of shape (m, l, ...)
        """

        def step(states: np.ndarray, idx: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, StepResult]:
            result = self.step(states, actions)
            return np.asarray(result.next_states, dtype=np.float64), result

        return closed_loop_rollouts(starts.observations, starts.observations, policy, length, self.action_dim, step)

    def prepare_imagination(self) -> None:  # noqa: B027  (an optional hook: most models have nothing to check)
        """Check what :meth:`imagine` needs before the first rollout (called at an imagination callback's set-up);
        raises there rather than mid-run. Nothing to check by default."""

    def final_reward_expansion(self, state: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """
        A reward on the state reached after the last action (the appendix's r_{xx,T}); none by default.

        :param state: (state_dim,) x_T
        :return: r_T, r_x (tangent_dim,), r_xx (tangent_dim, tangent_dim)
        """
        n = getattr(self, "tangent_dim", self.state_dim)
        return 0.0, np.zeros(n), np.zeros((n, n))


class LearnedDynamicsModel(DynamicsModel):
    """
    What a learned model adds to :class:`DynamicsModel`: whether it has a fit yet, and its own random numbers.

    Subclass it for a model of your own; a missing method is then a ``TypeError`` when the model is built. An
    imagination callback rolls out only once :attr:`is_fitted` is true and seeds an unseeded model (``user_seeded``
    false) once from the algorithm's seed. A model fitted on the replay buffer by the callback subclasses
    :class:`BufferFittedModel`; one fitted elsewhere (:class:`~sb3_naf.dynamics.TVLGModel`, refitted on episodes by
    :class:`~sb3_naf.callbacks.LearnedILQGCallback`) subclasses this class directly.
    """

    #: whether the model has been fitted (subclasses keep it current, as an attribute or a property)
    is_fitted: bool = False
    #: True when the user gave the model a seed: a callback then leaves its random numbers alone
    user_seeded: bool = False

    @abstractmethod
    def seed(self, seed: int | None = None) -> None:
        """
        Re-seed the model's random numbers (fits, sampled predictions).

        :param seed: ``None``: fresh entropy
        """

    def disagreement(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray | None:
        """
        How uncertain the model is about each step, for models that can say (an ensemble's spread of its members).

        :param states: (B, state_dim)
        :param actions: (B, action_dim), env units
        :return: (B,) non-negative, or None for a model without such a measure
        """
        return None

    #: the attribute that holds the model's ``np.random.Generator`` (None: it has none), carried across a resume by
    #: :meth:`random_state` / :meth:`set_random_state`
    rng_attribute: str | None = None

    def random_state(self) -> dict[str, Any] | None:
        """:return: the state of the model's generator (what an imagination callback's ``save`` keeps), or None"""
        if self.rng_attribute is None:
            return None
        return getattr(self, self.rng_attribute).bit_generator.state

    def set_random_state(self, state: dict[str, Any] | None) -> None:
        """:param state: what :meth:`random_state` returned (None: nothing to restore)"""
        if state is not None and self.rng_attribute is not None:
            getattr(self, self.rng_attribute).bit_generator.state = state


class BufferFittedModel(LearnedDynamicsModel):
    """A learned model that :class:`~sb3_naf.callbacks.ImaginationRolloutCallback` refits on the real transitions of
    the algorithm's replay buffer every ``model_train_freq`` env steps (:class:`~sb3_naf.dynamics.EnsembleModel`)."""

    def mean_prediction(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """
        The model's expected next state (what a validation compares with real transitions); default: :meth:`step`'s.

        :param states: (B, state_dim)
        :param actions: (B, action_dim), env units
        :return: (B, state_dim)
        """
        return np.asarray(self.step(states, actions).next_states)

    @abstractmethod
    def fit_replay_buffer(self, buffer: Any, **fit_kwargs: Any) -> dict[str, Any]:
        """
        Fit on the real transitions of an SB3 replay buffer (stored: raw observations, actions scaled to [-1, 1]).

        :param buffer: the algorithm's ``replay_buffer``
        :param fit_kwargs: the callback's ``model_train_kwargs``
        :return: scalar statistics of the fit, logged under ``model/<key>``
        """


def as_batch(states: np.ndarray, actions: np.ndarray, state_dim: int, action_dim: int) -> tuple[np.ndarray, np.ndarray]:
    """
    A model's batched inputs as float64 arrays, one row per transition (a single row may come without its batch axis).

    :param states: (B, state_dim) or (state_dim,)
    :param actions: (B, action_dim) or (action_dim,)
    :return: states (B, state_dim), actions (B, action_dim)
    :raises ValueError: for any other shapes
    """
    states = np.atleast_2d(np.asarray(states, dtype=np.float64))
    actions = np.atleast_2d(np.asarray(actions, dtype=np.float64))
    if (
        states.ndim != 2
        or actions.ndim != 2
        or states.shape[1] != state_dim
        or actions.shape[1] != action_dim
        or len(states) != len(actions)
    ):
        raise ValueError(
            f"Expected states (B, {state_dim}) and actions (B, {action_dim}), got {states.shape} and {actions.shape}"
        )
    return states, actions


#: (states (B, state_dim), rollout indices (B,), actions (B, action_dim)) -> (next observations, StepResult with next
#: states, rewards and terminations): one batched step of the rollouts still running
RolloutStep = Callable[[np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, StepResult]]


def closed_loop_rollouts(
    observations: np.ndarray,
    states: np.ndarray,
    policy: RolloutPolicy,
    length: int,
    action_dim: int,
    step: RolloutStep,
) -> ImaginedRollouts:
    """
    The loop every :meth:`DynamicsModel.imagine` shares: ``length`` steps of the policy and the model's ``step`` over
    the rollouts still running, each stopped after its first termination.

    :param observations: (m, *obs_shape) start observations (copied: the rollouts advance them)
    :param states: (m, state_dim) the model's start states (copied), or the observations for observation models
    :param policy: (obs, rollout indices) -> actions (env units)
    :param length: l
    :param action_dim: m's action size
    :param step: one batched model step of the running rollouts
    :return: the rollouts, arrays of shape (m, l, ...)
    """
    obs = np.array(observations, dtype=np.float64)
    states = np.array(states, dtype=np.float64)
    m = len(obs)
    out = ImaginedRollouts(
        np.zeros((m, length, *obs.shape[1:])),
        np.zeros((m, length, action_dim)),
        np.zeros((m, length)),
        np.zeros((m, length, *obs.shape[1:])),
        np.zeros((m, length), dtype=bool),
        np.zeros((m, length), dtype=bool),
    )
    alive = np.ones(m, dtype=bool)
    for t in range(length):
        idx = np.flatnonzero(alive)
        if len(idx) == 0:
            break
        actions = np.asarray(policy(obs[idx], idx), dtype=np.float64).reshape(len(idx), -1)
        next_obs, result = step(states[idx], idx, actions)
        terminated = np.asarray(result.terminated, dtype=bool)
        out.observations[idx, t] = obs[idx]
        out.actions[idx, t] = actions
        out.rewards[idx, t] = result.rewards
        out.next_observations[idx, t] = next_obs
        out.terminated[idx, t] = terminated
        out.valid[idx, t] = True
        obs[idx], states[idx] = next_obs, result.next_states
        alive[idx] = ~terminated
    return out


def reference_continuations(
    starts: ImaginationStarts, length: int, observation_dim: int, action_dim: int, owner: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    The starts' recorded continuations, for a model that imagines deviations from the real trajectory
    (``uses_reference_trajectory``).

    :param starts: ``m`` starts with ``reference_observations`` and ``reference_actions`` of at least ``length`` steps
    :param length: l
    :param observation_dim: the flat observation size
    :param action_dim: the action size
    :param owner: the model's option, named in the errors (e.g. ``"TVLGModel(anchored_imagination=True)"``)
    :return: observations (m, l + 1, observation_dim), actions (m, l, action_dim), both flat, and (m, l) whether step
        k can be anchored (x_{t+k}, u_{t+k} and x_{t+k+1} recorded, and every step before it)
    """
    if starts.reference_observations is None or starts.reference_actions is None:
        raise ValueError(
            f"{owner} needs the starts' reference_observations and reference_actions (the recorded continuation of each "
            "start's episode; ImaginationRolloutCallback supplies them)"
        )
    m = len(starts.observations)
    obs = np.asarray(starts.reference_observations, dtype=np.float64).reshape(m, -1, observation_dim)
    act = np.asarray(starts.reference_actions, dtype=np.float64).reshape(m, -1, action_dim)
    if obs.shape[1] < length + 1 or act.shape[1] < length:
        raise ValueError(
            f"{owner} for {length} steps needs references of {length + 1} observations and {length} actions, got "
            f"{obs.shape[1]} and {act.shape[1]}"
        )
    obs, act = obs[:, : length + 1], act[:, :length]
    recorded = np.all(np.isfinite(act), axis=2) & np.all(np.isfinite(obs[:, 1:]), axis=2)
    # a step is anchored only while every step before it was (the continuation is one contiguous stretch)
    return obs, act, np.cumprod(recorded, axis=1).astype(bool)
