"""
Base class of the paper's task domains (appendix Table 1) as Gymnasium MuJoCo environments.

The contract every domain keeps, because the planner (iLQG / MPC) and imagination rollouts on the true model set
the simulator state and must get exactly the env's observations and rewards:

- **All task state is MuJoCo state.** Random targets and objects are bodies on joints (in ``qpos``), fixed targets
  are sites of the model; nothing that changes within an episode is a Python attribute. Joints rather than mocap
  bodies, because ``mujoco.rollout`` carries ``mjSTATE_FULLPHYSICS`` (time, qpos, qvel, act, ...) from step to
  step and mocap positions are not part of it.
- **Observation, reward and termination are functions of state vectors** (the ``mjSTATE_FULLPHYSICS`` layout of
  :meth:`NAFMujocoEnv.get_sim_state`, batched over a leading dimension): :meth:`observation_from_state`,
  :meth:`reward_terms` / :meth:`reward` of (state, action, next state), :meth:`terminated`. ``step()`` itself uses
  these functions, so a model that reproduces the state reproduces the env's observations and rewards exactly.
- Actions: wrong shape or non-finite values raise ``ValueError``; out-of-bounds values are clipped to the action
  space (MuJoCo's ``ctrlrange`` clamping, made explicit so that the reward's control cost sees the applied action).
- Finite horizon through ``TimeLimit`` (``max_episode_steps`` at registration): truncation, not termination.
"""

import os
from typing import Any, ClassVar

import mujoco
import numpy as np
from gymnasium import spaces, utils
from gymnasium.envs.mujoco.mujoco_env import MujocoEnv

from sb3_naf.common.kinematics import Kinematics

ASSETS_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "assets")

#: The state layout of all state-vector functions: what ``mujoco.rollout`` takes and returns.
STATE_SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS


class NAFMujocoEnv(MujocoEnv, utils.EzPickle):
    """
    A Gymnasium MuJoCo env whose observation, reward and termination are functions of the MuJoCo state.

    Subclasses set :attr:`xml_file`, :attr:`frame_skip`, :attr:`default_camera_config` and implement
    :meth:`reset_model` (write ``qpos`` / ``qvel`` with ``self.np_random``), :meth:`observation_from_state` and
    :meth:`reward_terms`; :meth:`terminated` defaults to never.

    :param render_mode: ``None``, ``"human"``, ``"rgb_array"`` or ``"depth_array"``
    :param width: render width in pixels
    :param height: render height in pixels
    :param kwargs: passed on to the subclass's ``__init__`` (task parameters), kept for pickling
    """

    metadata: dict[str, Any] = {"render_modes": ["human", "rgb_array", "depth_array"]}
    action_space: spaces.Box
    #: file name of the MJCF model in ``sb3_naf/envs/assets/``
    xml_file: ClassVar[str] = ""
    #: MuJoCo steps per env step
    frame_skip: int = 1
    #: free-camera settings for rendering (see ``MujocoRenderer``)
    default_camera_config: ClassVar[dict[str, Any]] = {}

    def __init__(self, render_mode: str | None = None, width: int = 480, height: int = 480, **kwargs: Any) -> None:
        utils.EzPickle.__init__(self, render_mode=render_mode, width=width, height=height, **kwargs)
        MujocoEnv.__init__(
            self,
            os.path.join(ASSETS_DIR, self.xml_file),
            self.frame_skip,
            observation_space=None,
            render_mode=render_mode,
            width=width,
            height=height,
            default_camera_config=self.default_camera_config,
        )
        self.metadata = {**self.metadata, "render_fps": int(np.round(1.0 / self.dt))}
        # Private data for the state-vector functions, so they never disturb the simulation being stepped.
        self._kinematics = Kinematics(self.model)
        self.state_size = mujoco.mj_stateSize(self.model, STATE_SPEC)
        # Offsets of qpos / qvel in a state vector (layout: time, qpos, qvel, act, ...).
        self._qpos_slice = slice(1, 1 + self.model.nq)
        self._qvel_slice = slice(1 + self.model.nq, 1 + self.model.nq + self.model.nv)
        obs = self.observation_from_state(self.get_sim_state()[None])[0]
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=obs.shape, dtype=np.float64)

    # ----------------------------------------------------------------------------------------------------------------
    # State vectors
    def get_sim_state(self, spec: int = STATE_SPEC) -> np.ndarray:
        """
        :param spec: ``mjtState`` bit mask; the default is the layout the state-vector functions take
        :return: the simulator state, shape (state_size,), float64
        """
        state = np.empty(mujoco.mj_stateSize(self.model, spec))
        mujoco.mj_getState(self.model, self.data, state, spec)
        return state

    def set_sim_state(self, state: np.ndarray, spec: int = STATE_SPEC) -> None:
        """
        Restore a state from :meth:`get_sim_state` (``mjSTATE_INTEGRATION`` restores bit for bit, warm start included).

        :param state: shape (mj_stateSize(model, spec),)
        :param spec: the ``mjtState`` bit mask it was saved with
        """
        state = np.asarray(state, dtype=np.float64)
        expected = mujoco.mj_stateSize(self.model, spec)
        if state.shape != (expected,):
            raise ValueError(f"State of shape {state.shape} does not match the spec's size ({expected},)")
        mujoco.mj_setState(self.model, self.data, state, spec)
        mujoco.mj_forward(self.model, self.data)

    def state_qpos(self, states: np.ndarray) -> np.ndarray:
        """:param states: (B, state_size) :return: (B, nq) joint positions"""
        return states[..., self._qpos_slice]

    def state_qvel(self, states: np.ndarray) -> np.ndarray:
        """:param states: (B, state_size) :return: (B, nv) joint velocities"""
        return states[..., self._qvel_slice]

    def site_positions(self, states: np.ndarray, site_ids: list[int] | np.ndarray) -> np.ndarray:
        """
        World positions of sites by forward kinematics on private data.

        :param states: (B, state_size)
        :param site_ids: K site ids
        :return: (B, K, 3)
        """
        kin = self._kinematics
        return kin.gather(self.state_qpos(np.atleast_2d(states)), [(kin.data.site_xpos, site_ids)])[0]

    def body_frames(self, states: np.ndarray, body_ids: list[int] | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """
        World positions and rotation matrices of bodies by forward kinematics on private data.

        :param states: (B, state_size)
        :param body_ids: K body ids
        :return: positions (B, K, 3) and rotation matrices (B, K, 3, 3)
        """
        kin = self._kinematics
        pos, mat = kin.gather(self.state_qpos(np.atleast_2d(states)), [(kin.data.xpos, body_ids), (kin.data.xmat, body_ids)])
        return pos, mat.reshape(*mat.shape[:2], 3, 3)

    # ----------------------------------------------------------------------------------------------------------------
    # The functions subclasses define
    def observation_from_state(self, states: np.ndarray) -> np.ndarray:
        """
        :param states: (B, state_size)
        :return: observations (B, obs_dim), float64
        """
        raise NotImplementedError

    def reward_terms(self, states: np.ndarray, actions: np.ndarray, next_states: np.ndarray) -> dict[str, np.ndarray]:
        """
        The reward's named terms; the reward is their sum.

        :param states: (B, state_size) before the step
        :param actions: (B, action_dim), already within the action bounds
        :param next_states: (B, state_size) after the step
        :return: name -> (B,) float64
        """
        raise NotImplementedError

    def reward(self, states: np.ndarray, actions: np.ndarray, next_states: np.ndarray) -> np.ndarray:
        """
        r(x_t, u_t, x_{t+1}), exactly what ``step()`` returns.

        :param states: (B, state_size)
        :param actions: (B, action_dim); clipped to the action bounds as ``step()`` does
        :param next_states: (B, state_size)
        :return: (B,) float64
        """
        actions = np.clip(np.atleast_2d(actions), self.action_space.low, self.action_space.high)
        terms = self.reward_terms(np.atleast_2d(states), actions, np.atleast_2d(next_states))
        return np.sum(list(terms.values()), axis=0)

    def terminated(self, next_states: np.ndarray) -> np.ndarray:
        """
        :param next_states: (B, state_size)
        :return: (B,) bool; the paper's domains never terminate by default (the horizon truncates)
        """
        return np.zeros(np.atleast_2d(next_states).shape[0], dtype=bool)

    # ----------------------------------------------------------------------------------------------------------------
    # Gymnasium API
    def check_action(self, action: Any) -> np.ndarray:
        """
        :param action: (action_dim,)
        :return: the action as float64, clipped to the action bounds
        :raises ValueError: wrong shape or non-finite entries
        """
        action = np.asarray(action, dtype=np.float64)
        if action.shape != self.action_space.shape:
            raise ValueError(f"Action of shape {action.shape} given, {type(self).__name__} expects {self.action_space.shape}")
        if not np.all(np.isfinite(action)):
            raise ValueError(f"Non-finite action {action} given to {type(self).__name__}")
        return np.clip(action, self.action_space.low, self.action_space.high)

    def _get_obs(self) -> np.ndarray:
        return self.observation_from_state(self.get_sim_state()[None])[0]

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:  # type: ignore[override]
        action = self.check_action(action)
        state = self.get_sim_state()
        self.do_simulation(action, self.frame_skip)
        # Bring positions up to date for rendering and scripted controllers (mj_step leaves them one substep behind);
        # kinematics only, the integration state is untouched.
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)
        next_state = self.get_sim_state()
        terms = self.reward_terms(state[None], action[None], next_state[None])
        reward = float(np.sum([value[0] for value in terms.values()]))
        terminated = bool(self.terminated(next_state[None])[0])
        obs = self.observation_from_state(next_state[None])[0]
        info = {name: float(value[0]) for name, value in terms.items()}
        info.update(self._step_info(next_state))
        if self.render_mode == "human":
            self.render()
        return obs, reward, terminated, False, info

    def _step_info(self, next_state: np.ndarray) -> dict[str, Any]:
        """Extra ``info`` entries (for example ``is_success``) from the state after the step, shape (state_size,)."""
        return {}

    def reset_model(self) -> np.ndarray:
        raise NotImplementedError

    def make_scripted_controller(self) -> Any:
        """:return: this task's hand-written reference controller (a ``sb3_naf.envs.scripted.ScriptedController``)"""
        raise NotImplementedError(f"{type(self).__name__} has no scripted controller")
