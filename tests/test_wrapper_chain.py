"""WrapperChain: the maps between a simulator and the wrapped env around it, in both directions; unwrap_vec_env."""

import subprocess
import sys
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.wrappers import (
    ClipAction,
    NormalizeReward,
    RescaleAction,
    StickyAction,
    TimeAwareObservation,
    TransformAction,
    TransformObservation,
    TransformReward,
)
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor, VecNormalize

from sb3_naf.common.env_util import (
    MPC_DIRECTIONS,
    STEP_DIRECTIONS,
    ActionUnits,
    WrapperChain,
    WrapperTransforms,
    registered_spec,
    unwrap_vec_env,
    vec_env_layers,
)
from sb3_naf.common.utils import in_process_envs


class Simulator(gym.Env):
    """A stand-in simulator with asymmetric action bounds that records the action it was stepped with."""

    def __init__(self) -> None:
        self.action_space = spaces.Box(np.array([-1.0, 0.0], np.float32), np.array([1.0, 3.0], np.float32))
        self.observation_space = spaces.Box(-np.inf, np.inf, (2,), np.float64)
        self.last_action: np.ndarray | None = None

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        return np.array([0.5, -1.5]), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        self.last_action = np.asarray(action)
        return np.array([0.25, 3.0]), 1.5, False, False, {}


def rescaled_chain() -> gym.Env:
    """Two RescaleActions to [0, 1] in a ClipAction (whose space is unbounded: it can only be outermost), under a
    TimeLimit and a Monitor."""
    inner = RescaleAction(Simulator(), np.array([-2.0, -4.0], np.float32), np.array([2.0, 4.0], np.float32))
    return Monitor(
        gym.wrappers.TimeLimit(ClipAction(RescaleAction(inner, np.float32(0.0), np.float32(1.0))), max_episode_steps=10)
    )


def affine_reference(env: gym.Env, action: np.ndarray) -> np.ndarray:
    """The reference map of actions: each RescaleAction inverted in float64, innermost first, then float32."""
    out = np.asarray(action, dtype=np.float64)
    maps = []
    inner = env
    while isinstance(inner, gym.Wrapper):
        if isinstance(inner, RescaleAction):
            maps.insert(0, [np.asarray(b, np.float64) for b in (inner.action_space.low, inner.action_space.high)])
            maps[0] += [np.asarray(b, np.float64) for b in (inner.env.action_space.low, inner.env.action_space.high)]
        inner = inner.env
    for outer_low, outer_high, inner_low, inner_high in maps:
        out = outer_low + (out - inner_low) * (outer_high - outer_low) / (inner_high - inner_low)
    return out.astype(np.float32)


# ----------------------------------------------------------------------------------------------------------------------
# Actions, both directions


def test_rescale_chain_round_trips_and_maps_as_the_env_does() -> None:
    env = rescaled_chain()
    chain = WrapperChain(env, "test", needs=(*MPC_DIRECTIONS, *STEP_DIRECTIONS))
    rng = np.random.default_rng(0)
    low, high = env.unwrapped.action_space.low, env.unwrapped.action_space.high
    simulator = rng.uniform(low, high, size=(20, 2))
    wrapped = chain.action_from_simulator(simulator)
    assert wrapped.dtype == np.float32 and wrapped.shape == (20, 2)
    assert np.all(wrapped >= -1e-6) and np.all(wrapped <= 1.0 + 1e-6)  # the outer RescaleAction's [0, 1]
    np.testing.assert_array_equal(wrapped, affine_reference(env, simulator))  # bit for bit as the reference
    back = np.stack([chain.action_to_simulator(a) for a in wrapped])
    np.testing.assert_allclose(back, simulator, rtol=1e-5, atol=1e-5)  # simulator -> wrapped -> simulator
    env.reset(seed=0)
    for a in wrapped[:3]:  # and what the env itself gives the simulator
        env.step(a)
        np.testing.assert_array_equal(env.unwrapped.last_action, chain.action_to_simulator(a))
    np.testing.assert_array_equal(ActionUnits(env, "test")(simulator), wrapped)  # ActionUnits: the same map


def test_a_non_invertible_action_wrapper_is_refused_only_where_inversion_is_needed() -> None:
    base = Simulator()
    env = TransformAction(base, lambda a: 0.5 * a, base.action_space)
    with pytest.raises(ValueError, match=r"^MPCController plans .*action wrapper TransformAction .*can be inverted"):
        WrapperChain(env, "MPCController", needs=MPC_DIRECTIONS)
    with pytest.raises(ValueError, match="can be inverted"):
        ActionUnits(env, "MPCController")
    chain = WrapperChain(env, "Imagination", needs=STEP_DIRECTIONS)  # a pure map forwards: fine
    np.testing.assert_array_equal(chain.action_to_simulator(np.array([1.0, 2.0])), [0.5, 1.0])
    with pytest.raises(ValueError, match=r"Imagination plans .*TransformAction .*can be inverted"):
        chain.action_from_simulator(np.zeros(2))  # refused when used


def test_a_stateful_action_wrapper_is_refused_by_both_action_directions_only() -> None:
    env = StickyAction(Simulator(), repeat_action_probability=0.5)
    for needs in [("action_from_simulator",), ("action_to_simulator",)]:
        with pytest.raises(ValueError, match="StickyAction"):
            WrapperChain(env, "user", needs=needs)
    chain = WrapperChain(env, "user", needs=("observation_from_simulator", "reward_from_simulator"))
    np.testing.assert_array_equal(chain.observation_from_simulator(np.ones(2)), np.ones(2))
    assert chain.reward_from_simulator(2.0) == 2.0


# ----------------------------------------------------------------------------------------------------------------------
# Observations and rewards


def test_observation_and_reward_transforms_apply_innermost_first() -> None:
    """Non-commuting transforms: x + 1 inside, 2 x outside gives 2 (x + 1), not 2 x + 1; as the env's step does."""
    base = Simulator()
    space = base.observation_space
    env: gym.Env = TransformObservation(TransformObservation(base, lambda o: o + 1.0, space), lambda o: 2.0 * o, space)
    env = TransformReward(TransformReward(env, lambda r: r + 1.0), lambda r: 2.0 * r)
    chain = WrapperChain(env, "test", needs=STEP_DIRECTIONS)
    np.testing.assert_array_equal(chain.observation_from_simulator(np.array([0.25, 3.0])), [2.5, 8.0])
    assert chain.reward_from_simulator(1.5) == 5.0
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs, chain.observation_from_simulator(np.array([0.5, -1.5])))
    obs, reward, *_ = env.step(np.zeros(2, np.float32))
    np.testing.assert_array_equal(obs, chain.observation_from_simulator(np.array([0.25, 3.0])))
    assert reward == chain.reward_from_simulator(1.5)
    assert not chain.identity


def test_action_transforms_apply_outermost_first() -> None:
    base = Simulator()
    space = base.action_space
    env = TransformAction(TransformAction(base, lambda a: 2.0 * a, space), lambda a: a + 1.0, space)
    chain = WrapperChain(env, "test", needs=STEP_DIRECTIONS)
    np.testing.assert_array_equal(chain.action_to_simulator(np.array([0.5, 1.0])), [3.0, 4.0])  # 2 (a + 1)
    env.reset(seed=0)
    env.step(np.array([0.5, 1.0], np.float32))
    np.testing.assert_array_equal(base.last_action, [3.0, 4.0])


def test_stateful_wrappers_are_refused_only_for_what_they_change() -> None:
    time_aware = TimeAwareObservation(
        gym.wrappers.TimeLimit(RescaleAction(Simulator(), np.float32(-2.0), np.float32(2.0)), 10)
    )
    WrapperChain(time_aware, "MPCController", needs=MPC_DIRECTIONS)  # MPC accepts it (it changes no action)
    chain = WrapperChain(time_aware, "user", needs=("action_to_simulator", "reward_from_simulator"))
    with pytest.raises(ValueError, match=r"user reproduces .*cannot reproduce the wrapper TimeAwareObservation"):
        chain.observation_from_simulator(np.zeros(2))
    with pytest.raises(ValueError, match=r"^Imagination reproduces .*TimeAwareObservation"):
        WrapperTransforms(time_aware, "Imagination")
    # a plain gym.Wrapper may change anything a step maps; only inverting actions looks at action wrappers alone
    normalized = NormalizeReward(Simulator())
    for direction in STEP_DIRECTIONS:
        with pytest.raises(ValueError, match="cannot reproduce the wrapper NormalizeReward"):
            WrapperChain(normalized, "user", needs=(direction,))
    WrapperChain(normalized, "user", needs=MPC_DIRECTIONS)


def test_the_outermost_offending_wrapper_is_named_and_unknown_directions_are_refused() -> None:
    env = TimeAwareObservation(gym.wrappers.TimeLimit(NormalizeReward(Simulator()), 10))
    with pytest.raises(ValueError, match="TimeAwareObservation"):
        WrapperChain(env, "user", needs=STEP_DIRECTIONS)
    with pytest.raises(ValueError, match="Unknown wrapper chain direction"):
        WrapperChain(Simulator(), "user", needs=("actions_backwards",))


def test_identity_only_with_pass_through_wrappers() -> None:
    chain = WrapperChain(Monitor(gym.wrappers.TimeLimit(Simulator(), 5)), "user", needs=(*MPC_DIRECTIONS, *STEP_DIRECTIONS))
    assert chain.identity
    action = np.array([0.3, 2.0])
    np.testing.assert_array_equal(chain.action_to_simulator(action), action)
    np.testing.assert_array_equal(chain.action_from_simulator(action), action.astype(np.float32))
    assert not WrapperChain(ClipAction(Simulator()), "user").identity


# ----------------------------------------------------------------------------------------------------------------------
# VecEnv wrappers


def test_unwrap_vec_env_gives_layers_outermost_first_and_the_base() -> None:
    base = DummyVecEnv([Simulator])
    monitor = VecMonitor(base)
    env = VecNormalize(monitor)
    layers, inner = unwrap_vec_env(env)
    assert layers == [env, monitor] and inner is base
    assert vec_env_layers(env) == [env, monitor]
    assert unwrap_vec_env(base) == ([], base)
    assert in_process_envs(env, "user") == base.envs


def test_registered_spec_reads_the_first_env_under_vec_wrappers() -> None:
    def make() -> gym.Env:
        env = gym.make("Pendulum-v1")
        return TransformObservation(env, lambda o: o, spaces.Box(-np.inf, np.inf, (3,), np.float32))

    spec, changed = registered_spec(VecNormalize(DummyVecEnv([make])))
    assert spec is not None and spec.id == "Pendulum-v1" and changed
    spec, changed = registered_spec(VecNormalize(DummyVecEnv([lambda: gym.make("Pendulum-v1")])))
    assert spec.id == "Pendulum-v1" and not changed


def test_gymnasiums_time_limit_passes_also_after_rl_zoo3_replaced_it() -> None:
    """rl-zoo3 replaces ``gymnasium.wrappers.TimeLimit`` by a subclass on import: envs made before (the original) and
    after (the subclass) are both pass-through, whichever was imported first."""
    code = (
        "import gymnasium as gym\n"
        "from gymnasium.wrappers import TimeLimit as Original\n"
        "import rl_zoo3.gym_patches\n"
        "from sb3_naf.common.env_util import STEP_DIRECTIONS, WrapperChain\n"
        "assert gym.wrappers.TimeLimit is not Original\n"
        "for env in (Original(gym.make('Pendulum-v1').unwrapped, 5), gym.make('Pendulum-v1')):\n"
        "    assert WrapperChain(env, 'user', needs=STEP_DIRECTIONS).identity\n"
    )
    pytest.importorskip("rl_zoo3")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]
