"""
Envs built "the way the training env was built": private copies for extra (MPC) episodes, and the map from the
simulator's action units to the units of a wrapped env's action space. Both guard against silent data corruption:
an episode recorded on an env without the user's wrappers, or an action stored in the wrong units, raises no error
anywhere downstream.
"""

import dataclasses
from collections.abc import Callable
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


class ActionUnits:
    """
    Maps actions from the simulator's units (``env.unwrapped.action_space``, what a model of the simulator such as
    :class:`~sb3_naf.dynamics.MujocoModel` plans in) to the units of ``env.action_space`` (what the env is stepped
    with and what SB3 scales into the buffer), through the action wrappers between them.

    Without it, an MPC action of 1.0 under ``RescaleAction(-2, 2)`` (simulator bounds [-1, 1]) is stepped as 0.5
    and stored as 0.5. Supported: ``RescaleAction`` (affine) and ``ClipAction`` (the identity inside the bounds);
    any other ``ActionWrapper`` cannot be inverted and is refused.

    :param env: the (possibly wrapped) env
    :param user: who needs the map, for the error message
    :raise ValueError: for an action wrapper that cannot be inverted
    """

    def __init__(self, env: gym.Env, user: str) -> None:
        # (outer low, outer high, inner low, inner high) of each RescaleAction, innermost first
        self._affine: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        inner: gym.Env = env
        while isinstance(inner, gym.Wrapper):
            if isinstance(inner, RescaleAction):
                outer_space, inner_space = inner.action_space, inner.env.action_space
                assert isinstance(outer_space, spaces.Box) and isinstance(inner_space, spaces.Box)
                bounds = (outer_space.low, outer_space.high, inner_space.low, inner_space.high)
                self._affine.insert(0, tuple(np.asarray(b, dtype=np.float64) for b in bounds))  # type: ignore[arg-type]
            elif isinstance(inner, gym.ActionWrapper) and not isinstance(inner, ClipAction):
                raise ValueError(
                    f"{user} plans in the simulator's action units and cannot map them through the action wrapper "
                    f"{type(inner).__name__} (only RescaleAction and ClipAction can be inverted). Apply it outside the "
                    "env given to the algorithm, or use a controller that acts in the wrapped env's units."
                )
            inner = inner.env

    def __call__(self, action: np.ndarray) -> np.ndarray:
        """
        :param action: (..., m) action(s) in the simulator's units
        :return: the same action(s) in the wrapped env's units, (..., m), float32
        """
        out = np.asarray(action, dtype=np.float64)
        for outer_low, outer_high, inner_low, inner_high in self._affine:
            out = outer_low + (out - inner_low) * (outer_high - outer_low) / (inner_high - inner_low)
        return out.astype(np.float32)


def _is_monitor(wrapper_spec: gym.envs.registration.WrapperSpec) -> bool:
    module, _, name = wrapper_spec.entry_point.partition(":")
    return name == Monitor.__name__ and module == Monitor.__module__


def vec_env_layers(env: VecEnv) -> list[VecEnvWrapper]:
    """The VecEnv wrappers of ``env``, outermost first."""
    layers = []
    inner: VecEnv = env
    while isinstance(inner, VecEnvWrapper):
        layers.append(inner)
        inner = inner.venv
    return layers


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


#: Wrappers that change nothing a model step must reproduce (SB3's Monitor, Gymnasium's checks and time limit: an
#: imagined rollout is cut after ``l`` steps by the caller, and its cut-off is a truncation anyway).
_PASS_THROUGH_WRAPPERS: tuple[type, ...] = (
    Monitor,
    gym.wrappers.TimeLimit,
    gym.wrappers.OrderEnforcing,
    gym.wrappers.PassiveEnvChecker,
)


class WrapperTransforms:
    """
    The pure functions of a wrapper chain, for models of the simulator under it (imagination on the true model): a
    wrapped env's action to the simulator's (each ``TransformAction``'s ``action()``, outermost first), the simulator's
    observation and reward to the wrapped env's (each ``TransformObservation`` / ``TransformReward``, innermost
    first). Stateful wrappers (``TimeAwareObservation``, ``NormalizeObservation``, ``NormalizeReward``, frame stacks)
    and any other wrapper cannot be reproduced from a state and are refused.

    :param env: the (possibly wrapped) env
    :param user: who needs the transforms, for the error message
    :raise ValueError: for a wrapper that cannot be reproduced
    """

    def __init__(self, env: gym.Env, user: str) -> None:
        chain: list[gym.Wrapper] = []
        inner: gym.Env = env
        while isinstance(inner, gym.Wrapper):
            chain.append(inner)
            inner = inner.env
        supported = (*_PASS_THROUGH_WRAPPERS, TransformAction, TransformObservation, TransformReward)
        for wrapper in chain:
            if not isinstance(wrapper, supported):
                raise ValueError(
                    f"{user} reproduces the env's steps from simulator states and cannot reproduce the wrapper "
                    f"{type(wrapper).__name__} (supported: pure TransformAction / TransformObservation / TransformReward "
                    "wrappers such as RescaleAction, FlattenObservation, ClipReward, and Monitor / TimeLimit)"
                )
        #: outermost first
        self._actions = [w for w in chain if isinstance(w, TransformAction)]
        #: innermost first
        self._observations = [w for w in reversed(chain) if isinstance(w, TransformObservation)]
        self._rewards = [w for w in reversed(chain) if isinstance(w, TransformReward)]

    @property
    def identity(self) -> bool:
        """True when the env's actions, observations and rewards are the simulator's."""
        return not (self._actions or self._observations or self._rewards)

    def action_to_simulator(self, action: np.ndarray) -> np.ndarray:
        """:param action: (m,) in the wrapped env's units :return: (m,) what the simulator gets"""
        for wrapper in self._actions:
            action = wrapper.action(action)
        return np.asarray(action)

    def observation_from_simulator(self, observation: np.ndarray) -> np.ndarray:
        """:param observation: the unwrapped env's observation :return: the wrapped env's"""
        for wrapper in self._observations:
            observation = wrapper.observation(observation)
        return np.asarray(observation)

    def reward_from_simulator(self, reward: float) -> float:
        """:param reward: the unwrapped env's reward :return: the wrapped env's"""
        value: Any = reward
        for wrapper in self._rewards:
            value = wrapper.reward(value)
        return float(value)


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
        base = env
        while isinstance(base, VecEnvWrapper):
            base = base.venv
        if isinstance(base, DummyVecEnv):
            single = base.envs[0]
    if single is not None:
        return single.spec, single.observation_space != single.unwrapped.observation_space
    assert isinstance(env, VecEnv)
    return env.get_attr("spec", indices=[0])[0], False
