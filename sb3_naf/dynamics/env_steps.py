"""
Exact replicas of Gymnasium MuJoCo envs' ``step`` over many MjDatas at once, for imagination on the true model
(:meth:`~sb3_naf.dynamics.MujocoModel.imagine`).

The general path of imagination on a Gymnasium env calls the env's own ``step`` once per rollout and step, on a
private copy of the env whose ``data`` is swapped for each rollout's MjData: exact for any env, but most of the time
goes to the env's Python (shape checks, named body lookups, concatenations, the info dict). A replica here steps each
MjData with ``mujoco.mj_step`` as ``MujocoEnv.do_simulation`` does and computes the observations, rewards and
terminations of all rollouts with one set of array operations. A replica is used only for the exact class it copies
(a subclass may override ``step``), and ``tests/test_imagination.py`` checks it against the env's own ``step``.

Why not ``mujoco.rollout``: Reacher-v5's observation and reward read ``data.xpos`` after ``mj_step``, and with its
RK4 integrator those are the kinematics of the last integrator stage, not of a state ``mujoco.rollout`` returns.
"""

from collections.abc import Callable

import mujoco
import numpy as np
from gymnasium.envs.mujoco.mujoco_env import MujocoEnv

#: (MjDatas (m,), actions (m, nu) in the action space's dtype) -> (observations (m, obs_dim), rewards (m,),
#: terminated (m,) bool): one env step of each MjData, advancing it
EnvStepFn = Callable[[list[mujoco.MjData], np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]


def _reacher_v5_step(env: MujocoEnv) -> EnvStepFn:
    """Gymnasium's ``ReacherEnv`` (reacher_v5.py): ``do_simulation``, then ``_get_obs`` and ``_get_rew`` of the new data."""
    model, frame_skip = env.model, int(env.frame_skip)
    tip, target = model.body("fingertip").id, model.body("target").id
    dist_w, ctrl_w = float(env._reward_dist_weight), float(env._reward_control_weight)  # type: ignore[attr-defined]
    nq = model.nq

    def step(datas: list[mujoco.MjData], actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        m = len(datas)
        qpos, qvel, vec, dist = np.empty((m, nq)), np.empty((m, 2)), np.empty((m, 3)), np.empty(m)
        for i, data in enumerate(datas):
            data.ctrl[:] = actions[i]
            mujoco.mj_step(model, data, nstep=frame_skip)
            mujoco.mj_rnePostConstraint(model, data)  # as MujocoEnv._step_mujoco_simulation (cfrc_ext etc.)
            qpos[i], qvel[i] = data.qpos, data.qvel[:2]
            vec[i] = data.xpos[tip] - data.xpos[target]  # get_body_com("fingertip") - get_body_com("target")
            # the env's 1-D norm (a BLAS dot): the batched norm differs from it in the last bit
            dist[i] = np.linalg.norm(vec[i])
        obs = np.concatenate([np.cos(qpos[:, :2]), np.sin(qpos[:, :2]), qpos[:, 2:], qvel, vec[:, :2]], axis=1)
        # _get_rew: the control cost in the action's dtype (float32 under SB3, as the env computes it), the
        # distance in float64
        reward_ctrl = -np.square(actions).sum(axis=1) * ctrl_w
        rewards = -dist * dist_w + reward_ctrl
        return obs, rewards.astype(np.float64), np.zeros(m, dtype=bool)

    return step


def _half_cheetah_v5_step(env: MujocoEnv) -> EnvStepFn:
    """
    Gymnasium's ``HalfCheetahEnv`` (half_cheetah_v5.py): the x velocity from ``qpos[0]`` before and after
    ``do_simulation``, the observation of ``qpos`` (without x unless configured) and ``qvel``, never a termination.

    ``do_simulation``'s ``mj_rnePostConstraint`` is left out: it fills only force quantities (``cacc``, ``cfrc_*``) that
    neither this env's observation and reward nor the next ``mj_step`` read, so the MjDatas' states stay the env's bit
    for bit (``tests/test_imagination.py``).
    """
    model, frame_skip = env.model, int(env.frame_skip)
    forward_w, ctrl_w = float(env._forward_reward_weight), float(env._ctrl_cost_weight)  # type: ignore[attr-defined]
    first = 1 if env._exclude_current_positions_from_observation else 0  # type: ignore[attr-defined]
    dt = env.dt
    nq, nv = model.nq, model.nv

    def step(datas: list[mujoco.MjData], actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        m = len(datas)
        x_before, qpos, qvel = np.empty(m), np.empty((m, nq)), np.empty((m, nv))
        for i, data in enumerate(datas):
            x_before[i] = data.qpos[0]
            data.ctrl[:] = actions[i]
            mujoco.mj_step(model, data, nstep=frame_skip)
            qpos[i], qvel[i] = data.qpos, data.qvel
        obs = np.concatenate([qpos[:, first:], qvel], axis=1)
        x_velocity = (qpos[:, 0] - x_before) / dt
        # control_cost: the weight times the sum of squares in the action's dtype (float32 under SB3), as the env
        ctrl_cost = ctrl_w * np.square(actions).sum(axis=1)
        rewards = forward_w * x_velocity - ctrl_cost
        return obs, rewards.astype(np.float64), np.zeros(m, dtype=bool)

    return step


def exact_step_function(env: MujocoEnv) -> EnvStepFn | None:
    """
    :param env: an unwrapped Gymnasium MuJoCo env
    :return: the env's batched replica of ``step``, or ``None`` where there is none (the caller steps the env itself):
        Reacher-v5 and HalfCheetah-v5, for their exact classes only
    """
    from gymnasium.envs.mujoco.half_cheetah_v5 import HalfCheetahEnv
    from gymnasium.envs.mujoco.reacher_v5 import ReacherEnv

    replicas: dict[type, Callable[[MujocoEnv], EnvStepFn]] = {
        ReacherEnv: _reacher_v5_step,
        HalfCheetahEnv: _half_cheetah_v5_step,
    }
    factory = replicas.get(type(env))
    return factory(env) if factory is not None else None


def replica_reads_state_only(env: MujocoEnv) -> bool:
    """
    :param env: an unwrapped Gymnasium MuJoCo env with a replica (:func:`exact_step_function`)
    :return: whether its replica reads nothing of an MjData but the integration state (``mjSTATE_INTEGRATION``:
        qpos, qvel, act, warm start, ...) before its ``mj_step``: then a start is that recorded state alone, with no
        replay of the step before it (HalfCheetah-v5: only ``qpos[0]``; Reacher-v5 replays it, see the module's note)
    """
    from gymnasium.envs.mujoco.half_cheetah_v5 import HalfCheetahEnv

    return type(env) is HalfCheetahEnv
