"""
The true simulator as a :class:`~sb3_naf.dynamics.DynamicsModel`: batched env steps through ``mujoco.rollout`` on
private ``MjData`` (the env being trained is never touched), Jacobians by batched centred finite differences of the
whole env step, and the env's reward as a function of states. Its imagination rollouts are in
:mod:`~sb3_naf.dynamics.mujoco_imagination`.
"""

import contextlib
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium.envs.mujoco.mujoco_env import MujocoEnv
from mujoco import rollout as mj_rollout

from sb3_naf.dynamics import mujoco_imagination
from sb3_naf.dynamics.base import (
    DynamicsModel,
    ImaginationStarts,
    ImaginedRollouts,
    RewardExpansion,
    RolloutPolicy,
    StepResult,
)
from sb3_naf.dynamics.env_steps import EnvStepFn
from sb3_naf.dynamics.mujoco_imagination import RECORD_SPEC
from sb3_naf.dynamics.rewards import StateRewardFn, TerminationFn, state_reward_functions

#: The state layout: what ``mujoco.rollout`` carries between steps (time, qpos, qvel, act, plugin state).
STATE_SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS


class MujocoModel(DynamicsModel):
    """
    True-model dynamics of a Gymnasium MuJoCo env (Gymnasium's v5 envs and the ``sb3_naf/`` domains).

    A state is the ``mjSTATE_FULLPHYSICS`` vector (``mj_getState``), an action is in the env's units. One model step is
    one env step: ``frame_skip`` MuJoCo steps with the control held, as ``MujocoEnv.do_simulation`` does, so RK4 models
    and frame skips are exact (``mjd_transitionFD`` refuses RK4 and covers a single MuJoCo step).

    Tangent coordinates (Jacobians, reward derivatives, deviations): [dq (nv), dq_dot (nv), d_act (na)], with
    ``mj_integratePos`` / ``mj_differentiatePos`` for free and ball joints; the time entry is left out.

    :param env: a Gymnasium MuJoCo env (wrappers are looked through); only its model is used, its data never
    :param nthread: threads of ``mujoco.rollout`` (1: the calling thread)
    :param reward_fn: r(states, actions, next_states) -> (B,), overriding the built-in state-space reward of the env
        (``sb3_naf.dynamics.rewards``)
    :param termination_fn: next_states -> (B,) bool, overriding the built-in one
    :param fd_eps: step of the finite differences of the Jacobians (tangent coordinates and actions)
    :param fd_method: ``"central"`` (default, error O(eps^2)) or ``"forward"`` (error O(eps), half the transitions:
        for MPC, where the linearisation is most of the work)
    :param hessian_eps: step of the second differences of the reward (larger: second differences lose digits)
    :param reward_hessian: ``"gauss-newton"`` (default, fast) or ``"full"`` (second differences of the whole step),
        see :meth:`reward_expansion`
    :param require_reward: False builds the model also for an env without a known state-space reward (what
        :meth:`imagine` needs on Gymnasium's envs, which steps the env's own code): then only the methods that need
        the reward (``step``, ``rollout``, ``reward_expansion``, iLQG / MPC) raise, asking for ``reward_fn``
    """

    def __init__(
        self,
        env: gym.Env,
        nthread: int = 1,
        reward_fn: StateRewardFn | None = None,
        termination_fn: TerminationFn | None = None,
        fd_eps: float = 1e-6,
        hessian_eps: float = 1e-4,
        reward_hessian: str = "gauss-newton",
        fd_method: str = "central",
        require_reward: bool = True,
    ) -> None:
        base = env.unwrapped
        if not isinstance(base, MujocoEnv):
            raise TypeError(f"MujocoModel needs a Gymnasium MuJoCo env (MujocoEnv), got {type(base).__name__}")
        model = base.model
        # State that mjSTATE_FULLPHYSICS does not carry cannot be restored by a step from a state vector.
        if model.nmocap > 0 or model.nuserdata > 0:
            raise ValueError(
                f"{type(base).__name__} has mocap bodies or userdata, which mjSTATE_FULLPHYSICS does not carry: "
                "its state cannot be restored from a state vector"
            )
        if nthread < 1:
            raise ValueError(f"nthread must be >= 1, got {nthread}")
        if reward_hessian not in ("gauss-newton", "full"):
            raise ValueError(f"reward_hessian must be 'gauss-newton' or 'full', got {reward_hessian!r}")
        self.reward_hessian = reward_hessian
        if fd_method not in ("central", "forward"):
            raise ValueError(f"fd_method must be 'central' or 'forward', got {fd_method!r}")
        self.fd_method = fd_method
        self._reward_inputs: np.ndarray | None = None
        self._linearization_cache: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        self.env = base
        #: the env as given, wrappers included: imagination reproduces its (pure) wrappers
        self.wrapped_env = env
        self._imagination: tuple[Any, Any, list[mujoco.MjData], EnvStepFn | None] | None = None
        self.model = model
        self.frame_skip = int(base.frame_skip)
        self.nq, self.nv, self.na = model.nq, model.nv, model.na
        self.state_dim = mujoco.mj_stateSize(model, STATE_SPEC)
        self.tangent_dim = 2 * self.nv + self.na
        self.action_dim = model.nu
        action_space = base.action_space
        assert isinstance(action_space, gym.spaces.Box)  # MujocoEnv._set_action_space makes a Box
        self.action_low = action_space.low.astype(np.float64)
        self.action_high = action_space.high.astype(np.float64)
        self.fd_eps = fd_eps
        self.hessian_eps = hessian_eps
        self.nthread = nthread
        self._datas = [mujoco.MjData(model) for _ in range(nthread)]
        self._pool = mj_rollout.Rollout(nthread=nthread) if nthread > 1 else None
        # Free and ball joints have quaternions in qpos: positions are perturbed and differenced on the manifold.
        self._has_quaternions = bool(np.any(np.isin(model.jnt_type, [mujoco.mjtJoint.mjJNT_FREE, mujoco.mjtJoint.mjJNT_BALL])))
        # Without quaternions (nq == nv) and plugin state, tangent coordinates are the state vector minus its time.
        self._plain_tangent = not self._has_quaternions and self.state_dim == 1 + self.tangent_dim
        self._qpos = slice(1, 1 + self.nq)
        self._qvel = slice(1 + self.nq, 1 + self.nq + self.nv)
        self._act = slice(1 + self.nq + self.nv, 1 + self.nq + self.nv + self.na)
        builtin_reward, builtin_termination = state_reward_functions(base)
        if reward_fn is None and builtin_reward is None:
            message = f"No state-space reward is known for {type(base).__name__}: pass reward_fn(states, actions, next_states)"
            if require_reward:
                raise ValueError(message)

            def builtin_reward(states: np.ndarray, actions: np.ndarray, next_states: np.ndarray) -> np.ndarray:
                raise ValueError(message)

        self.reward_fn: StateRewardFn = reward_fn or builtin_reward  # type: ignore[assignment]
        self.termination_fn: TerminationFn = termination_fn or builtin_termination

    # ----------------------------------------------------------------------------------------------------------------
    # States of the real env
    def get_state(self, env: gym.Env | None = None) -> np.ndarray:
        """:return: the (given or own) env's current state, shape (state_dim,)"""
        data = (env.unwrapped if env is not None else self.env).data  # type: ignore[attr-defined]
        state = np.empty(self.state_dim)
        mujoco.mj_getState(self.model, data, state, STATE_SPEC)
        return state

    def set_state(self, env: gym.Env, state: np.ndarray) -> None:
        """Put an env into a state (``mj_setState`` + ``mj_forward``, as ``MujocoEnv.set_state`` does)."""
        data = env.unwrapped.data  # type: ignore[attr-defined]
        mujoco.mj_setState(self.model, data, np.asarray(state, dtype=np.float64), STATE_SPEC)
        mujoco.mj_forward(self.model, data)

    # ----------------------------------------------------------------------------------------------------------------
    # Simulation
    def _simulate(self, states: np.ndarray, controls: np.ndarray) -> np.ndarray:
        """
        :param states: (B, state_dim)
        :param controls: (B, nstep, nu), one control per MuJoCo step
        :return: the state after each MuJoCo step, (B, nstep, state_dim)
        """
        states = np.ascontiguousarray(states, dtype=np.float64)
        controls = np.ascontiguousarray(controls, dtype=np.float64)
        if self._pool is not None:
            out, _ = self._pool.rollout(self.model, self._datas, states, controls)
        else:
            out, _ = mj_rollout.rollout(self.model, self._datas[0], states, controls)
        return out

    def _check(self, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        states = np.atleast_2d(np.asarray(states, dtype=np.float64))
        actions = np.atleast_2d(np.asarray(actions, dtype=np.float64))
        if states.shape[1] != self.state_dim or actions.shape[1] != self.action_dim or len(states) != len(actions):
            raise ValueError(
                f"Expected states (B, {self.state_dim}) and actions (B, {self.action_dim}), got {states.shape} and "
                f"{actions.shape}"
            )
        return states, actions

    def _transition(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """:return: next states (B, state_dim) after ``frame_skip`` MuJoCo steps with each action held"""
        return self._simulate(states, np.repeat(actions[:, None, :], self.frame_skip, axis=1))[:, -1]

    def step(self, states: np.ndarray, actions: np.ndarray) -> StepResult:
        """
        One env step from each state, exactly as ``env.step`` from that state (after ``set_state``).

        :param states: (B, state_dim)
        :param actions: (B, action_dim), env units; MuJoCo clamps them to ``ctrlrange`` as in the env
        """
        states, actions = self._check(states, actions)
        next_states = self._transition(states, actions)
        rewards = self.reward_fn(states, actions, next_states)
        return StepResult(next_states, rewards, self.termination_fn(next_states))

    def transition(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """:param states: (B, state_dim) :param actions: (B, action_dim) :return: next states (B, state_dim)"""
        return self._transition(*self._check(states, actions))

    def reward(self, states: np.ndarray, actions: np.ndarray, next_states: np.ndarray) -> np.ndarray:
        """The state-space reward of simulated transitions, one batched call: (B,)"""
        return self.reward_fn(np.atleast_2d(states), np.atleast_2d(actions), np.atleast_2d(next_states))

    def rollout(self, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """
        Open-loop rollouts in one ``mujoco.rollout`` call.

        :param states: (B, state_dim)
        :param actions: (B, T, action_dim)
        :return: states (B, T + 1, state_dim), rewards (B, T), terminated (B, T)
        """
        states = np.atleast_2d(np.asarray(states, dtype=np.float64))
        actions = np.asarray(actions, dtype=np.float64)
        batch, horizon = actions.shape[:2]
        sub = self._simulate(states, np.repeat(actions, self.frame_skip, axis=1))
        fs = self.frame_skip
        traj = np.concatenate([states[:, None], sub[:, fs - 1 :: fs]], axis=1)
        flat = (batch * horizon, self.state_dim)
        rewards = self.reward_fn(
            traj[:, :-1].reshape(flat), actions.reshape(-1, self.action_dim), traj[:, 1:].reshape(flat)
        ).reshape(batch, horizon)
        terminated = self.termination_fn(traj[:, 1:].reshape(flat)).reshape(batch, horizon)
        return traj, rewards, terminated

    # ----------------------------------------------------------------------------------------------------------------
    # Tangent coordinates
    def state_difference(self, states: np.ndarray, reference: np.ndarray) -> np.ndarray:
        """
        :param states: (B, state_dim)
        :param reference: (B, state_dim) or (state_dim,)
        :return: (B, tangent_dim) = [dq, dq_dot, d_act]
        """
        states = np.atleast_2d(states)
        if self._plain_tangent:  # the state after its time entry is [qpos, qvel, act]: a plain difference
            return (states - reference)[:, 1:]
        reference = np.broadcast_to(reference, states.shape)
        out = np.empty((states.shape[0], self.tangent_dim))
        if self._has_quaternions:
            for i in range(states.shape[0]):
                mujoco.mj_differentiatePos(self.model, out[i, : self.nv], 1.0, reference[i, self._qpos], states[i, self._qpos])
        else:
            out[:, : self.nv] = states[:, self._qpos] - reference[:, self._qpos]
        out[:, self.nv : 2 * self.nv] = states[:, self._qvel] - reference[:, self._qvel]
        out[:, 2 * self.nv :] = states[:, self._act] - reference[:, self._act]
        return out

    def state_add(self, states: np.ndarray, deltas: np.ndarray) -> np.ndarray:
        """
        :param states: (B, state_dim) or (state_dim,)
        :param deltas: (B, tangent_dim)
        :return: states moved by deltas, (B, state_dim) (the inverse of :meth:`state_difference`)
        """
        deltas = np.atleast_2d(deltas)
        out = np.array(np.broadcast_to(states, (deltas.shape[0], self.state_dim)))
        if self._plain_tangent:
            out[:, 1:] += deltas
            return out
        if self._has_quaternions:
            for i in range(out.shape[0]):
                qpos = out[i, self._qpos].copy()
                mujoco.mj_integratePos(self.model, qpos, deltas[i, : self.nv], 1.0)
                out[i, self._qpos] = qpos
        else:
            out[:, self._qpos] += deltas[:, : self.nv]
        out[:, self._qvel] += deltas[:, self.nv : 2 * self.nv]
        out[:, self._act] += deltas[:, 2 * self.nv :]
        return out

    # ----------------------------------------------------------------------------------------------------------------
    # Derivatives
    def _perturbed(self, states: np.ndarray, actions: np.ndarray, eps: float) -> tuple[np.ndarray, np.ndarray]:
        """
        Centred stencil around each (x_t, u_t): +eps then -eps along each tangent direction, then each action
        coordinate.

        :return: states (T * 2 * (n + m), state_dim), actions (T * 2 * (n + m), action_dim)
        """
        horizon, n, m = len(states), self.tangent_dim, self.action_dim
        eye = np.eye(n + m)
        signed = np.concatenate([eps * eye, -eps * eye])  # (2(n+m), n+m): rows +e_0.. +e_{n+m-1}, -e_0..
        k = len(signed)
        base_states = np.repeat(states, k, axis=0)
        deltas = np.tile(signed, (horizon, 1))
        pert_states = self.state_add(base_states, deltas[:, :n]) if n else base_states
        pert_actions = np.repeat(actions, k, axis=0) + deltas[:, n:]
        return pert_states, pert_actions

    def linearize(self, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """
        A_t = d x_{t+1} / d x_t and B_t = d x_{t+1} / d u_t in tangent coordinates, by finite differences of the
        whole env step (step ``fd_eps``; centred: 2 (n + m) transitions per time step, forward: n + m + 1), all
        perturbations of all T steps in one batched ``mujoco.rollout`` call.

        :param states: (T, state_dim)
        :param actions: (T, action_dim)
        :return: A (T, tangent_dim, tangent_dim), B (T, tangent_dim, action_dim)
        """
        states, actions = self._check(states, actions)
        horizon, n, m = len(states), self.tangent_dim, self.action_dim
        pert_states, pert_actions = self._perturbed(states, actions, self.fd_eps)
        if self.fd_method == "forward":
            # Only the +eps half of the stencil, plus the nominal transition per time step.
            keep = np.tile(np.arange(2 * (n + m)) < n + m, horizon)
            pert_states = np.concatenate([pert_states[keep].reshape(horizon, n + m, -1), states[:, None]], axis=1)
            pert_actions = np.concatenate([pert_actions[keep].reshape(horizon, n + m, -1), actions[:, None]], axis=1)
            next_states = self._transition(pert_states.reshape(-1, self.state_dim), pert_actions.reshape(-1, m))
            next_states = next_states.reshape(horizon, n + m + 1, self.state_dim)
            plus, reference = next_states[:, : n + m], np.repeat(next_states[:, n + m :], n + m, axis=1)
            scale = self.fd_eps
        else:
            next_states = self._transition(pert_states, pert_actions).reshape(horizon, 2 * (n + m), self.state_dim)
            plus, reference = next_states[:, : n + m], next_states[:, n + m :]
            scale = 2 * self.fd_eps
        diff = self.state_difference(plus.reshape(-1, self.state_dim), reference.reshape(-1, self.state_dim))
        jac = diff.reshape(horizon, n + m, n).transpose(0, 2, 1) / scale
        a_mat, b_mat = jac[:, :, :n], jac[:, :, n:]
        self._linearization_cache = (states.copy(), actions.copy(), a_mat, b_mat)
        return a_mat, b_mat

    def reward_expansion(self, states: np.ndarray, actions: np.ndarray) -> RewardExpansion:
        """
        Quadratic expansion of r_t(x, u) = r(x, u, f(x, u)) along a trajectory.

        ``reward_hessian="gauss-newton"`` (default): the reward function's own derivatives with respect to its inputs
        (x, u, x'), by centred and second differences of the reward function alone (no simulation; step
        ``hessian_eps``, only over the input coordinates it depends on, found by probing once), chained through the
        linearised step x' = f + A dx + B du: gradient exact to first order, Hessian without the dynamics' curvature
        (the Gauss-Newton approximation iLQG makes anyway). ``"full"``: second differences of the whole step over all
        (n + m)^2 pairs, 2 (n + m)^2 transitions per time step (Reacher-v5: 200), the reference it is tested against.

        :param states: (T, state_dim)
        :param actions: (T, action_dim)
        """
        states, actions = self._check(states, actions)
        if self.reward_hessian == "full":
            return self._full_reward_expansion(states, actions)
        return self._gauss_newton_reward_expansion(states, actions)

    @staticmethod
    def _second_difference_offsets(d: int, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """
        Stencil for gradient and Hessian: z + h(e_i + e_j), z + h(e_i - e_j), z - h(e_i - e_j), z - h(e_i + e_j) for
        i <= j (i == j: the diagonal with step 2h), then z.

        :return: offsets (4 P + 1, d), and the pair indices iu, ju (P,)
        """
        iu, ju = np.triu_indices(d)
        eye = np.eye(d)
        plus, minus = eye[iu] + eye[ju], eye[iu] - eye[ju]
        offsets = np.concatenate([h * plus, h * minus, -h * minus, -h * plus, np.zeros((1, d))])
        return offsets, iu, ju

    @staticmethod
    def _from_second_differences(values: np.ndarray, iu: np.ndarray, ju: np.ndarray, d: int, h: float):
        """
        :param values: (T, 4 P + 1) function values on the stencil of :meth:`_second_difference_offsets`
        :return: value (T,), gradient (T, d), Hessian (T, d, d)
        """
        npairs = len(iu)
        fpp, fpm, fmp, fmm = (values[:, q * npairs : (q + 1) * npairs] for q in range(4))
        hess_pairs = (fpp - fpm - fmp + fmm) / (4 * h * h)
        hess = np.zeros((len(values), d, d))
        hess[:, iu, ju] = hess_pairs
        hess[:, ju, iu] = hess_pairs
        diag = iu == ju  # there fpp / fmm are f(z + 2h e_i) / f(z - 2h e_i)
        grad = (fpp[:, diag] - fmm[:, diag]) / (4 * h)
        return values[:, -1], grad, hess

    @staticmethod
    def _compact_offsets(d: int, h: float) -> np.ndarray:
        """
        A cheaper stencil of 1 + 2d + d(d-1)/2 points: z, z +- h e_i, z + h (e_i + e_j) for i < j (the reward
        function is evaluated on it for every time step, so this is 28 instead of 85 points for d = 6).

        :return: offsets (1 + 2d + d(d-1)/2, d)
        """
        eye = np.eye(d)
        iu, ju = np.triu_indices(d, k=1)
        return np.concatenate([np.zeros((1, d)), h * eye, -h * eye, h * (eye[iu] + eye[ju])])

    @staticmethod
    def _from_compact(values: np.ndarray, d: int, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """
        Centred gradient and diagonal (error O(h^2)), forward off-diagonal second differences (error O(h)).

        :param values: (T, 1 + 2d + d(d-1)/2) values on :meth:`_compact_offsets`
        :return: value (T,), gradient (T, d), Hessian (T, d, d)
        """
        f0 = values[:, 0]
        fp, fm = values[:, 1 : 1 + d], values[:, 1 + d : 1 + 2 * d]
        fpp = values[:, 1 + 2 * d :]
        grad = (fp - fm) / (2 * h)
        hess = np.zeros((len(values), d, d))
        idx = np.arange(d)
        hess[:, idx, idx] = (fp - 2 * f0[:, None] + fm) / (h * h)
        iu, ju = np.triu_indices(d, k=1)
        off = (fpp - fp[:, iu] - fp[:, ju] + f0[:, None]) / (h * h)
        hess[:, iu, ju] = off
        hess[:, ju, iu] = off
        return f0, grad, hess

    def _full_reward_expansion(self, states: np.ndarray, actions: np.ndarray) -> RewardExpansion:
        horizon, n, m = len(states), self.tangent_dim, self.action_dim
        d = n + m
        offsets, iu, ju = self._second_difference_offsets(d, self.hessian_eps)
        k = len(offsets)
        deltas = np.tile(offsets, (horizon, 1))
        pert_states = self.state_add(np.repeat(states, k, axis=0), deltas[:, :n])
        pert_actions = np.repeat(actions, k, axis=0) + deltas[:, n:]
        next_states = self._transition(pert_states, pert_actions)
        values = self.reward_fn(pert_states, pert_actions, next_states).reshape(horizon, k)
        r0, grad, hess = self._from_second_differences(values, iu, ju, d, self.hessian_eps)
        return RewardExpansion(r0, grad[:, :n], grad[:, n:], hess[:, :n, :n], hess[:, n:, n:], hess[:, n:, :n])

    def reward_inputs(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """
        The input coordinates of the reward function, in w = [dx (n), du (m), dx' (n)], that change its value: each is
        moved by +-1e-3 at up to three of the given transitions (and the result cached).

        :param states: (T, state_dim)
        :param actions: (T, action_dim)
        :return: sorted indices into w
        """
        if self._reward_inputs is not None:
            return self._reward_inputs
        n, m = self.tangent_dim, self.action_dim
        probe = np.linspace(0, len(states) - 1, min(3, len(states))).astype(int)
        x, u = states[probe], actions[probe]
        x_next = self._transition(x, u)
        d = 2 * n + m
        base = self.reward_fn(x, u, x_next)
        active = np.zeros(d, dtype=bool)
        for sign in (1e-3, -1e-3):
            w = np.repeat(sign * np.eye(d)[None], len(probe), axis=0).reshape(-1, d)
            xs = self.state_add(np.repeat(x, d, axis=0), w[:, :n])
            us = np.repeat(u, d, axis=0) + w[:, n : n + m]
            xn = self.state_add(np.repeat(x_next, d, axis=0), w[:, n + m :])
            change = self.reward_fn(xs, us, xn).reshape(len(probe), d) - base[:, None]
            active |= np.any(np.abs(change) > 1e-12, axis=0)
        self._reward_inputs = np.flatnonzero(active)
        return self._reward_inputs

    def _gauss_newton_reward_expansion(self, states: np.ndarray, actions: np.ndarray) -> RewardExpansion:
        horizon, n, m = len(states), self.tangent_dim, self.action_dim
        a_mat, b_mat = self._cached_linearize(states, actions)
        next_states = self._transition(states, actions)
        active = self.reward_inputs(states, actions)
        k = len(active)
        h = self.hessian_eps
        offsets = self._compact_offsets(k, h)
        full = np.zeros((len(offsets), 2 * n + m))
        full[:, active] = offsets
        ns = len(offsets)
        deltas = np.tile(full, (horizon, 1))
        xs = self.state_add(np.repeat(states, ns, axis=0), deltas[:, :n])
        us = np.repeat(actions, ns, axis=0) + deltas[:, n : n + m]
        xn = self.state_add(np.repeat(next_states, ns, axis=0), deltas[:, n + m :])
        values = self.reward_fn(xs, us, xn).reshape(horizon, ns)
        r0, g_w, h_w = self._from_compact(values, k, h)
        # dw / dz for z = (dx, du): rows [I 0], [0 I], [A B]; keep the active rows.
        dw_dz = np.zeros((horizon, 2 * n + m, n + m))
        dw_dz[:, :n, :n] = np.eye(n)
        dw_dz[:, n : n + m, n:] = np.eye(m)
        dw_dz[:, n + m :, :n] = a_mat
        dw_dz[:, n + m :, n:] = b_mat
        jac = dw_dz[:, active]  # (T, k, n + m)
        grad = np.einsum("tkz,tk->tz", jac, g_w)
        hess = np.einsum("tkz,tkl,tly->tzy", jac, h_w, jac)
        return RewardExpansion(r0, grad[:, :n], grad[:, n:], hess[:, :n, :n], hess[:, n:, n:], hess[:, n:, :n])

    def _cached_linearize(self, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`linearize`, reusing the last result for the same arrays (iLQG asks for both along one plan)."""
        cache = self._linearization_cache
        if cache is not None and np.array_equal(cache[0], states) and np.array_equal(cache[1], actions):
            return cache[2], cache[3]
        return self.linearize(states, actions)

    # ----------------------------------------------------------------------------------------------------------------
    # Imagination (Algorithm 2's rollouts on the true model)
    records_simulator_state = True

    def record_state(self, env: Any) -> np.ndarray:
        """:return: the env's ``mjSTATE_INTEGRATION`` vector, (record_dim,): what reproduces its next step exactly"""
        data = env.unwrapped.data
        record = np.empty(mujoco.mj_stateSize(self.model, RECORD_SPEC))
        mujoco.mj_getState(self.model, data, record, RECORD_SPEC)
        return record

    def prepare_imagination(self) -> None:
        """Check now what :meth:`imagine` needs (reproducible wrappers, a spec for the private env): raises early."""
        mujoco_imagination.setup(self)

    def imagine(self, starts: ImaginationStarts, policy: RolloutPolicy, length: int) -> ImaginedRollouts:
        """
        Closed-loop rollouts on the true simulator whose transitions are the real env's, number for number.

        - The ``sb3_naf/`` domains (observation, reward and termination are functions of the state): all ``m``
          rollouts advance in one batched ``mujoco.rollout`` call per step, from the recorded states.
        - Any other MuJoCo env (Gymnasium's v5 envs): each rollout has its own MjData, first put into the real env's
          condition by replaying the recorded previous step (quantities outside the state vector, such as the body
          positions of the last RK4 stage that Reacher-v5's observation and reward read, are then the real env's
          too); the replayed observation is checked against the recorded one. The MjDatas are stepped by the env's
          batched replica of ``step`` where ``sb3_naf.dynamics.env_steps`` has one (Reacher-v5), else by a private
          copy of the env with its own ``step``, one MjData at a time.

        The env's pure wrappers (``RescaleAction``, ``TransformObservation``, ``TransformReward`` families) are applied
        as the training env applies them; others are refused.

        :param starts: start points with ``records`` / ``previous_records`` / ``previous_actions`` / ``is_reset``
        :param policy: (obs, rollout indices) -> actions in the wrapped env's units
        :param length: l
        :return: the rollouts (m, l, ...), observations and actions in the wrapped env's units
        """
        if starts.records is None:
            raise ValueError("MujocoModel.imagine needs the recorded simulator states of the starts (record_state)")
        transforms, private, datas, replica = mujoco_imagination.setup(self)
        if private is None:
            return mujoco_imagination.imagine_batched(self, starts, policy, length, transforms)
        return mujoco_imagination.imagine_exact(self, starts, policy, length, transforms, private, datas, replica)

    def _full_states(self, records: np.ndarray) -> np.ndarray:
        """(m, record_dim) integration states -> (m, state_dim) FULLPHYSICS states"""
        data = self._datas[0]
        out = np.empty((len(records), self.state_dim))
        for i, record in enumerate(records):
            mujoco.mj_setState(self.model, data, record, RECORD_SPEC)
            mujoco.mj_getState(self.model, data, out[i], STATE_SPEC)
        return out

    def close(self) -> None:
        """Stop the rollout thread pool."""
        if self._pool is not None:
            self._pool.__exit__(None, None, None)
            self._pool = None

    def __del__(self) -> None:
        with contextlib.suppress(Exception):  # interpreter shutdown may have torn down mujoco already
            self.close()

    def __repr__(self) -> str:
        return f"MujocoModel({type(self.env).__name__}, state_dim={self.state_dim}, nthread={self.nthread})"
