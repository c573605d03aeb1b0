"""
Rewards and terminations of MuJoCo envs as functions of state vectors (``mjSTATE_FULLPHYSICS``, batched), exactly
as the envs compute them, for :class:`~sb3_naf.dynamics.MujocoModel`.

Signature: ``reward_fn(states, actions, next_states) -> (B,)``.

One known, documented deviation: Gymnasium's Reacher-v5 reads body positions (``data.xpos``) right after ``mj_step``,
and those are the kinematics of the last *evaluation point* of the integrator (the fourth RK4 stage of the last
MuJoCo step), not of the state the step ends in. The state-space Reacher reward here uses the kinematics of the next
state, the quantity the env's reward stands for; it differs from the env's value by about 1e-6 (the fingertip's
motion within a fraction of a 0.01 s MuJoCo step). HalfCheetah-v5, Swimmer-v5 and the ``sb3_naf/`` domains read
``qpos`` or state functions and match exactly.
"""

from collections.abc import Callable

import mujoco
import numpy as np
from gymnasium.envs.mujoco.mujoco_env import MujocoEnv

from sb3_naf.common.kinematics import Kinematics

StateRewardFn = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
TerminationFn = Callable[[np.ndarray], np.ndarray]


def never_terminates(next_states: np.ndarray) -> np.ndarray:
    """:return: (B,) False"""
    return np.zeros(np.atleast_2d(next_states).shape[0], dtype=bool)


def _body_positions(kinematics: Kinematics, states: np.ndarray, body_ids: list[int]) -> np.ndarray:
    """:return: (B, K, 3) world positions of bodies by forward kinematics of each state's qpos"""
    qpos = states[:, 1 : 1 + kinematics.model.nq]
    return kinematics.gather(qpos, [(kinematics.data.xpos, body_ids)])[0]


def reacher_planar_kinematics(model: mujoco.MjModel) -> Callable[[np.ndarray], np.ndarray] | None:
    """
    Closed-form fingertip and target positions of Gymnasium's reacher.xml (a planar two-link arm on z hinges, the
    target on x / y slides), vectorised over states: the reward is evaluated on thousands of perturbed states per MPC
    step, and MuJoCo's kinematics one state at a time cost about 4 of the 22 ms of a Reacher-v5 MPC step. ``None`` when
    the model is not laid out that way (another XML): the caller then uses MuJoCo's kinematics.

    :return: states (B, state_dim) -> positions (B, 2, 3) of [fingertip, target]
    """
    try:
        b0, b1, tip, target = (model.body(n).id for n in ("body0", "body1", "fingertip", "target"))
        joints = [model.joint(n).id for n in ("joint0", "joint1", "target_x", "target_y")]
    except KeyError:
        return None
    z, x, y = np.array([0.0, 0, 1]), np.array([1.0, 0, 0]), np.array([0.0, 1, 0])
    layout_ok = (
        model.nq == 4
        and list(model.body_parentid[[b0, b1, tip, target]]) == [0, b0, b1, 0]
        and np.all(model.body_quat[[b0, b1, tip, target]] == [1.0, 0, 0, 0])
        and list(model.jnt_bodyid[joints]) == [b0, b1, target, target]
        and list(model.jnt_qposadr[joints]) == [0, 1, 2, 3]
        and np.all(model.jnt_pos[joints] == 0.0)
        and all(np.array_equal(model.jnt_axis[j], a) for j, a in zip(joints, (z, z, x, y), strict=True))
    )
    if not layout_ok:
        return None
    p0, p1, p2, pt = (model.body_pos[b].copy() for b in (b0, b1, tip, target))
    qpos0 = model.qpos0.copy()

    def positions(states: np.ndarray) -> np.ndarray:
        q = states[:, 1:5] - qpos0  # MuJoCo rotates / slides by qpos - qpos0 (the joints' ref)
        c0, s0, c01, s01 = np.cos(q[:, 0]), np.sin(q[:, 0]), np.cos(q[:, 0] + q[:, 1]), np.sin(q[:, 0] + q[:, 1])
        out = np.empty((len(states), 2, 3))
        # fingertip = p0 + R(q0) p1 + R(q0 + q1) p2 (z rotations; the links' z offsets add up)
        out[:, 0, 0] = p0[0] + c0 * p1[0] - s0 * p1[1] + c01 * p2[0] - s01 * p2[1]
        out[:, 0, 1] = p0[1] + s0 * p1[0] + c0 * p1[1] + s01 * p2[0] + c01 * p2[1]
        out[:, 0, 2] = p0[2] + p1[2] + p2[2]
        out[:, 1, 0] = pt[0] + q[:, 2]
        out[:, 1, 1] = pt[1] + q[:, 3]
        out[:, 1, 2] = pt[2]
        return out

    return positions


def state_reward_functions(env: MujocoEnv) -> tuple[StateRewardFn | None, TerminationFn]:
    """
    The built-in state-space reward and termination of an (unwrapped) env, or ``(None, never_terminates)`` if none
    is known. Known: the ``sb3_naf/`` domains (their own ``reward`` / ``terminated``), Gymnasium's Reacher-v5,
    HalfCheetah-v5 and Swimmer-v5 (with the env's reward weights).
    """
    from sb3_naf.envs.base import NAFMujocoEnv

    if isinstance(env, NAFMujocoEnv):
        nafenv = env

        def naf_reward(states: np.ndarray, actions: np.ndarray, next_states: np.ndarray) -> np.ndarray:
            return nafenv.reward(states, actions, next_states)

        return naf_reward, nafenv.terminated

    name = type(env).__name__
    module = type(env).__module__
    model = env.model
    if name == "ReacherEnv" and module.endswith("reacher_v5"):
        kinematics = Kinematics(model)
        bodies = [model.body("fingertip").id, model.body("target").id]
        dist_w, ctrl_w = float(env._reward_dist_weight), float(env._reward_control_weight)  # type: ignore[attr-defined]
        planar = reacher_planar_kinematics(model)

        def reacher_reward(states: np.ndarray, actions: np.ndarray, next_states: np.ndarray) -> np.ndarray:
            # Reacher-v5 step(): do_simulation, then -|fingertip - target| (see the module docstring), -ctrl weight |u|^2.
            pos = planar(next_states) if planar is not None else _body_positions(kinematics, next_states, bodies)
            return -dist_w * np.linalg.norm(pos[:, 0] - pos[:, 1], axis=1) - ctrl_w * np.sum(np.square(actions), axis=1)

        return reacher_reward, never_terminates

    if (name, module.rsplit(".", 1)[-1]) in {("HalfCheetahEnv", "half_cheetah_v5"), ("SwimmerEnv", "swimmer_v5")}:
        forward_w, ctrl_w = float(env._forward_reward_weight), float(env._ctrl_cost_weight)  # type: ignore[attr-defined]
        dt = float(env.dt)

        def forward_reward(states: np.ndarray, actions: np.ndarray, next_states: np.ndarray) -> np.ndarray:
            # (qpos[0] after - qpos[0] before) / dt - ctrl_cost_weight |u|^2, as HalfCheetah-v5 / Swimmer-v5 step().
            velocity = (next_states[:, 1] - states[:, 1]) / dt
            return forward_w * velocity - ctrl_w * np.sum(np.square(actions), axis=1)

        return forward_reward, never_terminates

    return None, never_terminates


#: (obs (B, dx), actions (B, du), next_obs (B, dx)) -> (B,): a reward as a function of observations
ObservationRewardFn = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


def observation_reward_fn(env_id: str, env_kwargs: dict | None = None) -> ObservationRewardFn | None:
    """
    The reward of a registered env as a function of its (unwrapped) observations and actions, for the envs whose
    observation determines it exactly (learned observation models, :class:`~sb3_naf.dynamics.TVLGModel`, then
    need no reward fit): Gymnasium's ``Reacher-v5`` (its next observation holds fingertip - target),
    ``sb3_naf/CartpoleSwingup-v0`` (the next observation holds the cart position and the pole's
    cos), ``sb3_naf/Reacher3-v0`` / ``sb3_naf/Reacher3FixedTarget-v0`` (it holds fingertip - target) and
    ``sb3_naf/Peg-v0`` (it holds the arm's joint angles and velocities: the reward of the state they encode, alignment
    and success terms included). The cost weights are read from an env made with ``env_kwargs``. Others (Gymnasium's
    other envs) return None.

    :param env_id: the registered id
    :param env_kwargs: its ``spec.kwargs``
    :return: the reward function, or None
    """
    import gymnasium as gym

    from sb3_naf.envs.cartpole_swingup import CartpoleSwingupEnv
    from sb3_naf.envs.peg import PegEnv
    from sb3_naf.envs.reacher3 import Reacher3Env

    try:
        spec = gym.spec(env_id)
    except gym.error.Error:
        return None
    entry = spec.entry_point if isinstance(spec.entry_point, str) else ""
    if entry == "gymnasium.envs.mujoco.reacher_v5:ReacherEnv":
        reacher = gym.make(env_id, **(env_kwargs or {})).unwrapped
        reacher.close()
        dist_w, ctrl_w = float(reacher._reward_dist_weight), float(reacher._reward_control_weight)  # type: ignore[attr-defined]

        def reacher_v5(observations: np.ndarray, actions: np.ndarray, next_observations: np.ndarray) -> np.ndarray:
            # Reacher-v5's step reads the reward's fingertip - target from the same body positions as the next
            # observation's entries 8:10 (x, y; z is 0): exact, checked against the env's step in tests/test_rewards
            return -dist_w * np.linalg.norm(next_observations[:, 8:10], axis=1) - ctrl_w * np.sum(np.square(actions), axis=1)

        return reacher_v5
    if not entry.startswith("sb3_naf.envs."):
        return None
    env = gym.make(env_id, **(env_kwargs or {})).unwrapped
    env.close()
    if isinstance(env, CartpoleSwingupEnv):
        cart, ctrl = float(env.cart_cost_weight), float(env.ctrl_cost_weight)

        def cartpole(observations: np.ndarray, actions: np.ndarray, next_observations: np.ndarray) -> np.ndarray:
            # observation [x, cos theta, sin theta, x_dot, theta_dot]; CartpoleSwingupEnv.reward_terms on the next state
            x, cos_theta = next_observations[:, 0], next_observations[:, 1]
            return 0.5 * (1.0 + cos_theta) - cart * np.square(x) - ctrl * np.sum(np.square(actions), axis=1)

        return cartpole
    if isinstance(env, PegEnv):
        peg = env

        def peg_reward(observations: np.ndarray, actions: np.ndarray, next_observations: np.ndarray) -> np.ndarray:
            # observation [cos q (3), sin q (3), q_dot (3), tip (2), tip - bottom (2)]: the arm's whole state (the angles
            # modulo 2 pi, which the kinematics do not see), so PegEnv.reward of the state it encodes is the env's
            # reward (alignment and success terms included), checked against the env's step in tests/test_rewards
            next_states = np.zeros((len(next_observations), peg.state_size))
            next_states[:, peg._qpos_slice] = np.arctan2(next_observations[:, 3:6], next_observations[:, 0:3])
            next_states[:, peg._qvel_slice] = next_observations[:, 6:9]
            return peg.reward(next_states, actions, next_states)  # the reward reads the state after the step only

        return peg_reward
    if isinstance(env, Reacher3Env):
        ctrl = float(env.ctrl_cost_weight)

        def reacher3(observations: np.ndarray, actions: np.ndarray, next_observations: np.ndarray) -> np.ndarray:
            # observation [..., target (2), fingertip - target (2)]; Reacher3Env.reward_terms on the next state
            return -np.linalg.norm(next_observations[:, 11:13], axis=1) - ctrl * np.sum(np.square(actions), axis=1)

        return reacher3
    return None
