"""
Envs built "the way the training env was built": private copies for extra (MPC) episodes, and the maps between the
simulator under a wrapped env and the wrapped env (:class:`WrapperChain`: actions both ways, observations and rewards
from the simulator), used by MPC and imagination alike; :func:`unwrap_vec_env` for SB3's VecEnv wrappers. All guard
against silent data corruption: an episode recorded on an env without the user's wrappers, or an action stored in the
wrong units, raises no error anywhere downstream.
"""

import dataclasses
from collections.abc import Callable, Iterable
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.wrappers import ClipAction, RescaleAction, TransformAction, TransformObservation, TransformReward
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecEnvWrapper, VecMonitor, VecNormalize

#: VecEnv wrappers that leave what SB3 stores unchanged (VecNormalize: SB3 stores the original observations and
#: rewards; VecMonitor: statistics only). Any other changes the stored data in a way a private env cannot repeat.
TRANSPARENT_VEC_WRAPPERS: tuple[type[VecEnvWrapper], ...] = (VecNormalize, VecMonitor)

EnvFactory = Callable[[], gym.Env]


#: The directions a :class:`WrapperChain` can map, by the name of its method.
WRAPPER_DIRECTIONS: tuple[str, ...] = (
    "action_to_simulator",
    "action_from_simulator",
    "observation_from_simulator",
    "reward_from_simulator",
)

#: What MPC on a simulator model needs: its planned actions (simulator units) in the wrapped env's units.
MPC_DIRECTIONS: tuple[str, ...] = ("action_from_simulator",)

#: What a model step reproducing the env's step needs (imagination on the true model): the wrapped env's action to
#: the simulator's, the simulator's observation and reward to the wrapped env's.
STEP_DIRECTIONS: tuple[str, ...] = ("action_to_simulator", "observation_from_simulator", "reward_from_simulator")

#: Gymnasium's own TimeLimit, also once rl-zoo3 has replaced ``gymnasium.wrappers.TimeLimit`` by its subclass
#: (``rl_zoo3.gym_patches``, on import): envs made before the patch have the original, those made after the subclass.
_TIME_LIMIT: type = next(c for c in gym.wrappers.TimeLimit.__mro__ if c.__module__.startswith("gymnasium.wrappers"))

#: Wrappers that change nothing a model step must reproduce (SB3's Monitor, Gymnasium's checks and time limit: an
#: imagined rollout is cut after ``l`` steps by the caller, and its cut-off is a truncation anyway).
_PASS_THROUGH_WRAPPERS: tuple[type, ...] = (
    Monitor,
    _TIME_LIMIT,
    gym.wrappers.OrderEnforcing,
    gym.wrappers.PassiveEnvChecker,
)

#: The pure wrappers whose functions a model step applies (RescaleAction, ClipAction, FlattenObservation, ClipReward, ...)
_PURE_WRAPPERS: tuple[type, ...] = (TransformAction, TransformObservation, TransformReward)

#: Action wrappers whose map can be inverted: RescaleAction (affine), ClipAction (the identity inside the bounds).
_INVERTIBLE_ACTION_WRAPPERS: tuple[type, ...] = (RescaleAction, ClipAction)


#: The kind of wrapper that may change what each reproducing direction maps (a wrapper of none of these kinds, a plain
#: ``gym.Wrapper`` overriding ``step``, may change anything)
_CHANGES: dict[str, type] = {
    "action_to_simulator": gym.ActionWrapper,
    "observation_from_simulator": gym.ObservationWrapper,
    "reward_from_simulator": gym.RewardWrapper,
}


def _changes(wrapper: gym.Wrapper, direction: str) -> bool:
    """Whether ``wrapper`` may change what ``direction`` (one of :data:`STEP_DIRECTIONS`) maps."""
    return isinstance(wrapper, _CHANGES[direction]) or not isinstance(wrapper, tuple(_CHANGES.values()))


class WrapperChain:
    """
    The Gymnasium wrapper chain between a (possibly wrapped) env and its simulator (``env.unwrapped``), walked once,
    as maps in both directions, for models of the simulator under the wrappers:

    - :meth:`action_from_simulator`: simulator action units (``env.unwrapped.action_space``, what MPC on
      :class:`~sb3_naf.dynamics.MujocoModel` plans in) to the units of ``env.action_space`` (what the env is stepped
      with and what SB3 scales into the buffer): the inverse of the action wrappers, so only ``RescaleAction``
      (affine) and ``ClipAction`` (the identity inside the bounds) are supported. Without it, an MPC action of 1.0
      under ``RescaleAction(-2, 2)`` (simulator bounds [-1, 1]) is stepped as 0.5 and stored as 0.5.
    - :meth:`action_to_simulator`: the wrapped env's action to the simulator's (each ``TransformAction``'s
      ``action()``, outermost first, as the env applies them).
    - :meth:`observation_from_simulator`, :meth:`reward_from_simulator`: the simulator's observation and reward to
      the wrapped env's (each ``TransformObservation`` / ``TransformReward``, innermost first).

    These last three reproduce an env step from a simulator state (imagination on the true model): stateful
    wrappers (``TimeAwareObservation``, ``NormalizeObservation``, ``NormalizeReward``, frame stacks) and any other
    wrapper that may change what they map cannot be reproduced and are refused; ``Monitor`` and Gymnasium's
    ``TimeLimit`` / ``OrderEnforcing`` / ``PassiveEnvChecker`` change nothing they map.

    A direction refuses a chain only for what it maps: the directions in ``needs`` are checked here (ValueError now,
    before any data is made); any other one raises the same ValueError when called on a chain it cannot map.

    :param env: the (possibly wrapped) env
    :param user: who needs the maps, for the error message
    :param needs: the directions the user will call (names of the methods, see :data:`WRAPPER_DIRECTIONS`;
        :data:`MPC_DIRECTIONS` and :data:`STEP_DIRECTIONS` are what MPC and imagination need)
    :raise ValueError: for a direction in ``needs`` through a wrapper it cannot reproduce, or an unknown direction
    """

    def __init__(self, env: gym.Env, user: str, needs: Iterable[str] = ()) -> None:
        needs = tuple(needs)
        unknown = [n for n in needs if n not in WRAPPER_DIRECTIONS]
        if unknown:
            raise ValueError(f"Unknown wrapper chain direction(s) {unknown}: choose from {list(WRAPPER_DIRECTIONS)}")
        self.user = user
        #: the wrappers, outermost first
        self.wrappers: list[gym.Wrapper] = []
        inner: gym.Env = env
        while isinstance(inner, gym.Wrapper):
            self.wrappers.append(inner)
            inner = inner.env
        #: per direction, why it cannot be mapped (the first offending wrapper, outermost first); absent if it can be
        self._refusals: dict[str, str] = {}
        for wrapper in self.wrappers:
            for direction in WRAPPER_DIRECTIONS:
                if direction not in self._refusals:
                    message = self._refusal(wrapper, direction)
                    if message is not None:
                        self._refusals[direction] = message
            for direction in needs:  # eagerly, at the outermost wrapper any needed direction refuses
                if direction in self._refusals:
                    raise ValueError(self._refusals[direction])
        # (outer low, outer high, inner low, inner high) of each RescaleAction, innermost first
        self._affine: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        for wrapper in reversed(self.wrappers):
            if isinstance(wrapper, RescaleAction):
                outer_space, inner_space = wrapper.action_space, wrapper.env.action_space
                assert isinstance(outer_space, spaces.Box) and isinstance(inner_space, spaces.Box)
                bounds = (outer_space.low, outer_space.high, inner_space.low, inner_space.high)
                self._affine.append(tuple(np.asarray(b, dtype=np.float64) for b in bounds))  # type: ignore[arg-type]
        #: outermost first
        self._actions = [w for w in self.wrappers if isinstance(w, TransformAction)]
        #: innermost first
        self._observations = [w for w in reversed(self.wrappers) if isinstance(w, TransformObservation)]
        self._rewards = [w for w in reversed(self.wrappers) if isinstance(w, TransformReward)]

    def _refusal(self, wrapper: gym.Wrapper, direction: str) -> str | None:
        """Why ``direction`` cannot be mapped through ``wrapper``, or None if it can."""
        name = type(wrapper).__name__
        if direction == "action_from_simulator":
            if isinstance(wrapper, gym.ActionWrapper) and not isinstance(wrapper, _INVERTIBLE_ACTION_WRAPPERS):
                return (
                    f"{self.user} plans in the simulator's action units and cannot map them through the action wrapper "
                    f"{name} (only RescaleAction and ClipAction can be inverted). Apply it outside the env given to the "
                    "algorithm, or use a controller that acts in the wrapped env's units."
                )
            return None
        if isinstance(wrapper, (*_PASS_THROUGH_WRAPPERS, *_PURE_WRAPPERS)) or not _changes(wrapper, direction):
            return None
        return (
            f"{self.user} reproduces the env's steps from simulator states and cannot reproduce the wrapper {name} "
            "(supported: pure TransformAction / TransformObservation / TransformReward wrappers such as RescaleAction, "
            "FlattenObservation, ClipReward, and Monitor / TimeLimit)"
        )

    def _check(self, direction: str) -> None:
        if direction in self._refusals:
            raise ValueError(self._refusals[direction])

    @property
    def identity(self) -> bool:
        """True when the env's actions, observations and rewards are the simulator's (only pass-through wrappers)."""
        return all(isinstance(w, _PASS_THROUGH_WRAPPERS) for w in self.wrappers)

    def action_from_simulator(self, action: np.ndarray) -> np.ndarray:
        """
        :param action: (..., m) action(s) in the simulator's units
        :return: the same action(s) in the wrapped env's units, (..., m), float32 (the affine maps in float64)
        """
        if self._refusals:
            self._check("action_from_simulator")
        out = np.asarray(action, dtype=np.float64)
        for outer_low, outer_high, inner_low, inner_high in self._affine:
            out = outer_low + (out - inner_low) * (outer_high - outer_low) / (inner_high - inner_low)
        return out.astype(np.float32)

    def action_to_simulator(self, action: np.ndarray) -> np.ndarray:
        """:param action: (m,) in the wrapped env's units :return: (m,) what the simulator gets"""
        if self._refusals:
            self._check("action_to_simulator")
        for wrapper in self._actions:
            action = wrapper.action(action)
        return np.asarray(action)

    def observation_from_simulator(self, observation: np.ndarray) -> np.ndarray:
        """:param observation: the unwrapped env's observation :return: the wrapped env's"""
        if self._refusals:
            self._check("observation_from_simulator")
        for wrapper in self._observations:
            observation = wrapper.observation(observation)
        return np.asarray(observation)

    def reward_from_simulator(self, reward: float) -> float:
        """:param reward: the unwrapped env's reward :return: the wrapped env's"""
        if self._refusals:
            self._check("reward_from_simulator")
        value: Any = reward
        for wrapper in self._rewards:
            value = wrapper.reward(value)
        return float(value)


class ActionUnits(WrapperChain):
    """
    :meth:`WrapperChain.action_from_simulator` as a function: simulator action units to the wrapped env's, refusing
    at construction an action wrapper that cannot be inverted (ValueError).

    :param env: the (possibly wrapped) env
    :param user: who needs the map, for the error message
    """

    def __init__(self, env: gym.Env, user: str) -> None:
        super().__init__(env, user, needs=MPC_DIRECTIONS)

    def __call__(self, action: np.ndarray) -> np.ndarray:
        return self.action_from_simulator(action)


class WrapperTransforms(WrapperChain):
    """
    A :class:`WrapperChain` checked for :data:`STEP_DIRECTIONS`: a wrapper the model step cannot reproduce is refused
    at construction (ValueError).

    :param env: the (possibly wrapped) env
    :param user: who needs the transforms, for the error message
    """

    def __init__(self, env: gym.Env, user: str) -> None:
        super().__init__(env, user, needs=STEP_DIRECTIONS)


def unwrap_vec_env(env: VecEnv) -> tuple[list[VecEnvWrapper], VecEnv]:
    """
    :param env: an SB3 VecEnv, possibly wrapped
    :return: its VecEnv wrappers, outermost first, and the VecEnv under them (a ``DummyVecEnv``, ``SubprocVecEnv``, ...)
    """
    layers: list[VecEnvWrapper] = []
    inner: VecEnv = env
    while isinstance(inner, VecEnvWrapper):
        layers.append(inner)
        inner = inner.venv
    return layers, inner


def _is_monitor(wrapper_spec: gym.envs.registration.WrapperSpec) -> bool:
    module, _, name = wrapper_spec.entry_point.partition(":")
    return name == Monitor.__name__ and module == Monitor.__module__


def vec_env_layers(env: VecEnv) -> list[VecEnvWrapper]:
    """The VecEnv wrappers of ``env``, outermost first (:func:`unwrap_vec_env`'s first half)."""
    return unwrap_vec_env(env)[0]


def rebuild_env(training_env: VecEnv, user: str, env_factory: EnvFactory | None = None) -> gym.Env:
    """
    A private copy of the (first) training env, built the same way: with ``env_factory()`` when given, else
    ``gym.make`` of its full Gymnasium spec, which re-applies every wrapper added after ``gym.make`` (a
    ``RescaleAction``, a shorter ``TimeLimit``, observation wrappers, ``TimeAwareObservation``, ...) in order.
    SB3's ``Monitor`` only records statistics and is left out.

    :param training_env: the algorithm's VecEnv
    :param user: who needs the copy, for error messages
    :param env_factory: a function returning a fresh env built like the training env, for envs that ``gym.make``
        cannot rebuild (a wrapper without recorded constructor arguments, an env made without ``gym.make``)
    :return: the new env, checked to have the training env's observation and action spaces
    :raise ValueError: if the copy cannot be built or its spaces differ
    """
    for layer in vec_env_layers(training_env):
        if not isinstance(layer, TRANSPARENT_VEC_WRAPPERS):
            raise ValueError(
                f"{user} writes episodes of a private env beside the training env and cannot reproduce the VecEnv "
                f"wrapper {type(layer).__name__} (only {', '.join(w.__name__ for w in TRANSPARENT_VEC_WRAPPERS)} "
                "leave the stored data unchanged)"
            )
    if env_factory is not None:
        env = env_factory()
    else:
        spec = training_env.get_attr("spec", indices=[0])[0]
        if spec is None:
            raise ValueError(
                f"{user} rebuilds the training env from its Gymnasium spec, which this env has none of (it was not "
                "made with gym.make): pass env_factory=, a function that builds the env as the training env was built"
            )
        wrappers = tuple(w for w in spec.additional_wrappers if not _is_monitor(w))
        unrecorded = [w.name for w in wrappers if w.kwargs is None]
        if unrecorded:
            raise ValueError(
                f"{user} rebuilds the training env with gym.make from its spec, but the wrapper(s) {unrecorded} do not "
                "record their constructor arguments (gymnasium.utils.RecordConstructorArgs), so they cannot be "
                "re-applied: pass env_factory=, a function that builds the env as the training env was built"
            )
        env = gym.make(dataclasses.replace(spec, additional_wrappers=wrappers))
    for name in ("observation_space", "action_space"):
        expected, got = getattr(training_env, name), getattr(env, name)
        if expected != got:
            env.close()
            raise ValueError(
                f"{user}: the private env's {name} {got} differs from the training env's {expected}; pass env_factory=, "
                "a function that builds the env as the training env was built"
            )
    return env


def registered_spec(env: gym.Env | VecEnv) -> tuple[Any, bool]:
    """
    The registered spec of a Gymnasium env, or of a VecEnv's first env, and whether wrappers change its observation
    space (then rules written for the registered env's observations do not apply). For a ``SubprocVecEnv`` the
    wrappers cannot be seen from here and count as not changing it.

    :param env: a Gymnasium env or an SB3 VecEnv (possibly wrapped)
    :return: (the ``EnvSpec`` or None, observation space changed by wrappers)
    """
    single: gym.Env | None = env if isinstance(env, gym.Env) else None
    if isinstance(env, VecEnv):
        _, base = unwrap_vec_env(env)
        if isinstance(base, DummyVecEnv):
            single = base.envs[0]
    if single is not None:
        return single.spec, single.observation_space != single.unwrapped.observation_space
    assert isinstance(env, VecEnv)
    return env.get_attr("spec", indices=[0])[0], False
