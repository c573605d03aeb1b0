"""
The two paths of :meth:`MujocoModel.imagine <sb3_naf.dynamics.MujocoModel.imagine>`: batched ``mujoco.rollout`` steps
of the ``sb3_naf/`` domains, and per-rollout MjDatas stepped by the env's own ``step`` (on a private copy of the env)
or its batched replica (``sb3_naf.dynamics.env_steps``) for any other MuJoCo env. The functions here are steps of
the model's methods: ``self`` is the model.
"""

import dataclasses
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import mujoco
import numpy as np

from sb3_naf.common.env_util import STEP_DIRECTIONS, WrapperChain
from sb3_naf.dynamics.base import ImaginationStarts, ImaginedRollouts, RolloutPolicy, StepResult, closed_loop_rollouts
from sb3_naf.dynamics.env_steps import EnvStepFn, exact_step_function, replica_reads_state_only

if TYPE_CHECKING:
    from sb3_naf.dynamics.mujoco_model import MujocoModel

#: What imagination records of a real env: the full integration state (FULLPHYSICS + controls, warm start, ...),
#: with which a second MjData reproduces the real env's next step bit for bit.
RECORD_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION


def setup(self: "MujocoModel") -> tuple[WrapperChain, Any, list[mujoco.MjData], EnvStepFn | None]:
    """
    The wrapper transforms, a private copy of the unwrapped env (for envs without state functions), MjDatas, and
    the env's batched replica of ``step`` where ``env_steps`` has one
    """
    if self._imagination is None:
        transforms = WrapperChain(self.wrapped_env, "Imagination on the true model", STEP_DIRECTIONS)
        private = None
        if not hasattr(self.env, "observation_from_state"):
            spec = self.env.spec
            if spec is None:
                raise ValueError(
                    f"Imagination on the true model steps a private copy of {type(self.env).__name__}, which is made "
                    "from its Gymnasium spec: make the env with gym.make"
                )
            private = gym.make(dataclasses.replace(spec, additional_wrappers=())).unwrapped
            private.reset(seed=0)
        self._imagination = (transforms, private, [], exact_step_function(self.env) if private is not None else None)
    return self._imagination


def imagine_batched(
    self: "MujocoModel", starts: ImaginationStarts, policy: RolloutPolicy, length: int, transforms: WrapperChain
) -> ImaginedRollouts:
    """
    The rollouts of an env whose observation, reward and termination are functions of the state (the ``sb3_naf/``
    domains): all rollouts advance in one batched :meth:`~sb3_naf.dynamics.MujocoModel.step` per step, from the
    recorded states.

    :param starts: start points with ``records`` (m, record_dim)
    :param policy: (obs, rollout indices) -> actions in the wrapped env's units
    :param length: l
    :param transforms: the wrapped env's pure wrappers, applied as the training env applies them
    :return: the rollouts (m, l, ...)
    """

    def step(states: np.ndarray, idx: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, StepResult]:
        sim_actions = actions if transforms.identity else np.stack([transforms.action_to_simulator(a) for a in actions])
        result = self.step(states, sim_actions)
        next_obs = self.env.observation_from_state(result.next_states)  # type: ignore[attr-defined]
        if transforms.identity:
            return next_obs, result
        next_obs = np.stack([transforms.observation_from_simulator(o) for o in next_obs])
        rewards = np.array([transforms.reward_from_simulator(r) for r in result.rewards])
        return next_obs, StepResult(result.next_states, rewards, result.terminated)

    states = self._full_states(np.asarray(starts.records))
    return closed_loop_rollouts(starts.observations, states, policy, length, self.action_dim, step)


def imagine_exact(
    self: "MujocoModel",
    starts: ImaginationStarts,
    policy: RolloutPolicy,
    length: int,
    transforms: WrapperChain,
    private: Any,
    datas: list[mujoco.MjData],
    replica: EnvStepFn | None,
) -> ImaginedRollouts:
    """
    The rollouts of any other MuJoCo env: each on its own MjData, first put into the real env's condition (after a
    reset: the recorded state and ``mj_forward``; after a step: the recorded previous step replayed, and its
    observation checked against the recorded one), then stepped by ``replica`` or, without one, by the private env's
    own ``step``.

    :param starts: start points with ``records``, and ``previous_records`` / ``previous_actions`` for starts after a
        step
    :param policy: (obs, rollout indices) -> actions in the wrapped env's units
    :param length: l
    :param transforms: the wrapped env's pure wrappers, applied as the training env applies them
    :param private: the private copy of the unwrapped env, whose ``data`` is swapped for each rollout's (and restored)
    :param datas: the model's MjDatas of these rollouts, extended to ``m``
    :param replica: the env's batched replica of ``step`` (``sb3_naf.dynamics.env_steps``), or None
    :return: the rollouts (m, l, ...)
    """
    obs = np.array(starts.observations, dtype=np.float64)  # a copy: rollouts advance it
    m = len(obs)
    while len(datas) < m:
        datas.append(mujoco.MjData(self.model))
    is_reset = np.zeros(m, dtype=bool) if starts.is_reset is None else np.asarray(starts.is_reset, dtype=bool)
    if not np.all(is_reset) and (starts.previous_records is None or starts.previous_actions is None):
        raise ValueError("MujocoModel.imagine needs previous_records and previous_actions for starts after a step")
    own_data = private.data
    dtype = self.wrapped_env.action_space.dtype

    def simulate(idx: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One env step of MjDatas ``idx`` with ``actions`` (wrapped env units): (obs, rewards, terminated)."""
        # in the action space's dtype, as SB3 steps the env (Reacher-v5's control cost is computed in it), then
        # in what the action wrappers make of it
        sim_actions = np.asarray(actions).astype(dtype)
        if not transforms.identity:
            sim_actions = np.stack([np.asarray(transforms.action_to_simulator(a)) for a in sim_actions])
        if replica is not None:  # the env's step replicated over all rollouts (env_steps.py)
            next_obs, rewards, terminated = replica([datas[i] for i in idx.tolist()], sim_actions)
        else:
            steps = []
            for j, i in enumerate(idx.tolist()):
                private.data = datas[i]
                steps.append(private.step(sim_actions[j])[:3])
            next_obs = np.stack([np.asarray(o, dtype=np.float64) for o, _, _ in steps])
            rewards = np.array([r for _, r, _ in steps], dtype=np.float64)
            terminated = np.array([t for _, _, t in steps], dtype=bool)
        if not transforms.identity:
            next_obs = np.stack([transforms.observation_from_simulator(o) for o in next_obs])
            rewards = np.array([transforms.reward_from_simulator(r) for r in rewards])
        return next_obs, rewards, terminated

    try:
        if replica is not None and replica_reads_state_only(private):
            # the recorded states are all the replica reads: no replay of the step before each start (a sixth of the
            # MuJoCo steps of rollouts of l = 5 on HalfCheetah-v5; tests/test_imagination.py checks it bit for bit)
            for i, record in enumerate(np.asarray(starts.records)):
                mujoco.mj_setState(self.model, datas[i], record, RECORD_SPEC)
        else:
            _restore_conditions(self, starts, obs, is_reset, datas, simulate)

        def step(states: np.ndarray, idx: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, StepResult]:
            # each rollout's MjData carries its simulator state (states here are unused placeholders)
            next_obs, rewards, terminated = simulate(idx, actions)
            return next_obs, StepResult(states, rewards, terminated)

        out = closed_loop_rollouts(obs, np.zeros((m, 1)), policy, length, self.action_dim, step)
    finally:
        private.data = own_data
    return out


def _restore_conditions(
    self: "MujocoModel",
    starts: ImaginationStarts,
    obs: np.ndarray,
    is_reset: np.ndarray,
    datas: list[mujoco.MjData],
    simulate: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]],
) -> None:
    """
    Put each MjData into the real env's condition after the step that produced its start observation.

    :param starts: start points with ``records``, and ``previous_records`` / ``previous_actions`` for starts after a
        step
    :param obs: (m, obs_dim) the start observations, against which the replayed steps are checked
    :param is_reset: (m,) bool, the starts that are reset observations
    :param datas: the rollouts' MjDatas (at least m)
    :param simulate: (MjData indices, actions in the wrapped env's units) -> (obs, rewards, terminated), one env step
    :raises ValueError: when a replayed step does not reproduce its recorded observation
    """
    records = np.asarray(starts.records)
    for i in np.flatnonzero(is_reset):  # a reset sets the state and runs mj_forward (MujocoEnv.set_state)
        mujoco.mj_setState(self.model, datas[i], records[i], RECORD_SPEC)
        mujoco.mj_forward(self.model, datas[i])
    after_step = np.flatnonzero(~is_reset)
    if len(after_step):
        for i in after_step:
            mujoco.mj_setState(self.model, datas[i], starts.previous_records[i], RECORD_SPEC)  # type: ignore[index]
        replayed, _, _ = simulate(after_step, np.asarray(starts.previous_actions)[after_step])  # type: ignore[index]
        if not np.allclose(replayed, obs[after_step], rtol=1e-6, atol=1e-6):
            raise ValueError(
                f"Replaying the recorded step of {type(self.env).__name__} does not reproduce the recorded "
                "observation: the env has state outside MuJoCo's (randomness or Python attributes in step), so "
                "imagination on the true model cannot reproduce it"
            )
