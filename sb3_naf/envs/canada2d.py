"""``sb3_naf/Canada2d-v0``: the paper's "canada2d" (appendix Table 1), a 3-DOF planar arm holding a hockey stick
that strikes a puck from a random start location toward a random target location."""

from functools import cached_property
from typing import Any

import numpy as np

from sb3_naf.envs.base import NAFMujocoEnv
from sb3_naf.envs.scripted import ScriptedController

#: puck radius (m), canada2d.xml
BALL_RADIUS = 0.02
#: length (m) of each of the two first links, canada2d.xml
LINK_LENGTH = 0.12


class Canada2dEnv(NAFMujocoEnv):
    """
    3-DOF planar arm (links 0.12, 0.12 and a 0.1 shaft, torques ``gear=100`` on each joint, ``dt = 0.02`` s:
    4 implicit-fast steps of 5 ms) whose last link is a hockey stick with an L-shaped blade; a puck (radius 0.02,
    mass 0.05, slide joints with damping 0.4: it coasts about 0.125 s * its speed) must end on a target.
    Horizon: 100 steps (at registration).

    qpos: arm joints (3), puck xy (2), target xy (2).

    - Start: joint 0 uniform in [-pi, pi], joints 1, 2 uniform in [-1.5, 1.5] rad, joint velocities N(0, 0.05^2);
      puck at rest, uniform in the annulus 0.1 <= |puck| <= 0.25 around the base; target uniform in the annulus
      0.08 <= |target| <= 0.28, at least ``min_separation`` from the puck, with the straight shot passing at least
      ``base_clearance`` from the arm's base (rejection sampling).
    - Observation (19): cos q (3), sin q (3), q_dot (3), blade xy (2), puck xy (2), puck velocity (2),
      target xy (2), puck - target xy (2).
    - Reward: -|puck - target| (``reward_dist``) - blade_weight * |blade - puck| (``reward_blade``)
      - ctrl_cost_weight * |u|^2 (``reward_ctrl``) + success_bonus when the puck is within ``success_distance`` of
      the target (``reward_success``), all from the state after the step. ``info["is_success"]``: the same test.

    :param ctrl_cost_weight: weight of the squared-action penalty
    :param blade_weight: weight of the blade-to-puck distance (shaping: keep the stick near the puck)
    :param success_bonus: reward added at each step the puck is on the target
    :param success_distance: puck-to-target distance (m) counted as reached
    :param min_separation: smallest puck-to-target distance (m) at the start
    :param base_clearance: smallest distance (m) between the arm's base and the straight puck-to-target line
    """

    xml_file = "canada2d.xml"
    frame_skip = 4
    default_camera_config = {"distance": 1.0, "elevation": -90.0, "azimuth": 90.0, "lookat": np.array([0.0, 0.0, 0.0])}

    def __init__(
        self,
        ctrl_cost_weight: float = 0.05,
        blade_weight: float = 0.1,
        success_bonus: float = 0.5,
        success_distance: float = 0.03,
        min_separation: float = 0.1,
        base_clearance: float = 0.08,
        **kwargs: Any,
    ) -> None:
        self.ctrl_cost_weight = ctrl_cost_weight
        self.blade_weight = blade_weight
        self.success_bonus = success_bonus
        self.success_distance = success_distance
        self.min_separation = min_separation
        self.base_clearance = base_clearance
        super().__init__(
            ctrl_cost_weight=ctrl_cost_weight,
            blade_weight=blade_weight,
            success_bonus=success_bonus,
            success_distance=success_distance,
            min_separation=min_separation,
            base_clearance=base_clearance,
            **kwargs,
        )
        self.arm_dofs = np.arange(3)

    # Model constants, looked up on first use (the base class's __init__ already computes an observation).
    @cached_property
    def _blade(self) -> int:
        """id of the site at the blade's centre"""
        return self.model.site("blade").id

    @cached_property
    def _stick_base(self) -> int:
        """id of the site at the stick's base (joint 2)"""
        return self.model.site("stick_base").id

    def _blade_ball_target(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """
        :param states: (B, state_size)
        :return: blade xy, puck xy, target xy, each (B, 2)
        """
        qpos = self.state_qpos(states)
        blade = self.site_positions(states, [self._blade])[:, 0, :2]
        return blade, qpos[:, 3:5], qpos[:, 5:7]

    def observation_from_state(self, states: np.ndarray) -> np.ndarray:
        qpos, qvel = self.state_qpos(states), self.state_qvel(states)
        blade, ball, target = self._blade_ball_target(states)
        q = qpos[:, :3]
        return np.concatenate([np.cos(q), np.sin(q), qvel[:, :3], blade, ball, qvel[:, 3:5], target, ball - target], axis=1)

    def reward_terms(self, states: np.ndarray, actions: np.ndarray, next_states: np.ndarray) -> dict[str, np.ndarray]:
        blade, ball, target = self._blade_ball_target(next_states)
        dist = np.linalg.norm(ball - target, axis=1)
        return {
            "reward_dist": -dist,
            "reward_blade": -self.blade_weight * np.linalg.norm(blade - ball, axis=1),
            "reward_ctrl": -self.ctrl_cost_weight * np.sum(np.square(actions), axis=1),
            "reward_success": self.success_bonus * (dist < self.success_distance).astype(np.float64),
        }

    def _step_info(self, next_state: np.ndarray) -> dict[str, Any]:
        qpos = self.state_qpos(next_state)
        return {"is_success": bool(np.linalg.norm(qpos[3:5] - qpos[5:7]) < self.success_distance)}

    def _uniform_annulus(self, r_min: float, r_max: float) -> np.ndarray:
        """:return: (2,) a point uniform (by area) in the annulus r_min <= |x| <= r_max"""
        radius = np.sqrt(self.np_random.uniform(r_min**2, r_max**2))
        angle = self.np_random.uniform(-np.pi, np.pi)
        return radius * np.array([np.cos(angle), np.sin(angle)])

    def _valid_shot(self, ball: np.ndarray, target: np.ndarray) -> bool:
        """
        :param ball: (2,) puck start
        :param target: (2,) target
        :return: the target is at least ``min_separation`` from the puck, and the straight shot keeps
            ``base_clearance`` from the arm's base (the stick cannot drive the puck across its own base)
        """
        segment = target - ball
        s = np.clip(np.dot(-ball, segment) / np.dot(segment, segment), 0.0, 1.0)
        return bool(
            np.linalg.norm(segment) >= self.min_separation and np.linalg.norm(ball + s * segment) >= self.base_clearance
        )

    def reset_model(self) -> np.ndarray:
        qpos = np.zeros(self.model.nq)
        qpos[0] = self.np_random.uniform(-np.pi, np.pi)
        qpos[1:3] = self.np_random.uniform(-1.5, 1.5, size=2)
        qpos[3:5] = self._uniform_annulus(0.1, 0.25)
        # Rejection sampling (self.np_random only, so deterministic under the seed) keeps the task non-trivial.
        target = self._uniform_annulus(0.08, 0.28)
        while not self._valid_shot(qpos[3:5], target):
            target = self._uniform_annulus(0.08, 0.28)
        qpos[5:7] = target
        qvel = np.zeros(self.model.nv)
        qvel[:3] = 0.05 * self.np_random.standard_normal(3)
        self.set_state(qpos, qvel)
        return self._get_obs()

    def make_scripted_controller(self) -> ScriptedController:
        return Canada2dScripted(self)


#: the stick's striking surfaces: (contact point in the stick's frame (joint 2, x along the shaft), stick angle minus
#: the strike direction's angle). Poke with the blade's front face, sweep with the shaft's outer side, sweep with the
#: blade's end, pull with the blade's inner face (the pocket of the L; needed for pucks far out struck inwards).
STRIKE_MODES: tuple[tuple[np.ndarray, float], ...] = (
    (np.array([0.11, 0.025]), 0.0),
    (np.array([0.06, -0.01]), np.pi / 2),
    (np.array([0.1, 0.06]), -np.pi / 2),
    (np.array([0.09, 0.035]), np.pi),
)


def _rotation(angle: float) -> np.ndarray:
    """:return: (2, 2) planar rotation matrix"""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s], [s, c]])


def _wrap(angle: float) -> float:
    """:return: the angle wrapped to [-pi, pi]"""
    return float(np.arctan2(np.sin(angle), np.cos(angle)))


class Canada2dScripted(ScriptedController):
    """
    Phases: *approach* (a striking surface of the stick to a point behind the puck, opposite the target direction,
    the surface facing the target, by a via point beside the puck when the straight way would hit it), *strike* (the
    surface driven through the puck toward the target, aiming a little ahead of the puck, so the stick pushes it
    along the puck-target line and slows down near the target), *hold* (the stick stops once the puck is on the
    target). The puck leaving the stick sends it back to *approach*, so misses and short shots are struck again.
    The striking surface (:data:`STRIKE_MODES`) is picked, at each approach, as the one whose stroke the arm can
    follow furthest.

    Motion: joint-space PD to the analytic inverse kinematics of the stick's pose (surface point and angle).

    :param env: a :class:`Canada2dEnv` (wrappers are looked through)
    """

    #: distance (m) behind the puck's surface where the approach ends
    PRE_DISTANCE = 0.04
    #: furthest reach (m) of the stick's base (two 0.12 links), with a margin
    BASE_REACH = 0.23
    #: how far (m) ahead of the stick's contact point the strike aims
    STROKE_LEAD = 0.06
    #: free distance (m) kept between the contact point's path and the puck's surface during the approach
    CLEARANCE = 0.03
    #: lateral offset (m) of the via point beside the puck
    VIA_OFFSET = 0.1

    def __init__(self, env: Any) -> None:
        super().__init__(env)
        self.reset()

    def reset(self) -> None:
        """Start an episode: approach, striking surface to be picked."""
        self.phase = "approach"
        self.mode: int | None = None

    def _stroke_reach(self, mode: int, start: np.ndarray, end: np.ndarray, direction: np.ndarray) -> float:
        """
        :return: the fraction of the stroke start -> end (contact-point positions) the stick's base can follow with
            this surface (0 where even its start is out of reach)
        """
        point, offset = STRIKE_MODES[mode]
        shift = _rotation(float(np.arctan2(direction[1], direction[0])) + offset) @ point
        fractions = np.linspace(0.0, 1.0, 21)
        bases = start + fractions[:, None] * (end - start) - shift
        radius = np.linalg.norm(bases, axis=1)
        ok = (radius < self.BASE_REACH) & (radius > 0.03)
        return 0.0 if not ok[0] else float(fractions[np.argmin(ok)] if not ok.all() else 1.0)

    def _drive(self, mode: int, contact_target: np.ndarray, direction: np.ndarray, max_speed: float) -> np.ndarray:
        """
        Joint-space PD to the inverse kinematics of the pose that puts the mode's contact point on contact_target,
        facing direction (the two-link solution keeps the elbow's current side, so the arm never flips through the
        folded singularity, where task-space PD would whip the stick across the table).

        :param mode: index into :data:`STRIKE_MODES`
        :param contact_target: (2,) world xy
        :param direction: (2,) unit strike direction
        :param max_speed: joint-speed limit (rad/s)
        :return: (3,) controls
        """
        point, offset = STRIKE_MODES[mode]
        angle = float(np.arctan2(direction[1], direction[0])) + offset
        base = contact_target - _rotation(angle) @ point
        q = self.data.qpos[:3]
        radius = np.clip(np.linalg.norm(base), 0.02, 2 * LINK_LENGTH - 1e-3)
        elbow = np.arccos(np.clip(radius**2 / (2 * LINK_LENGTH**2) - 1.0, -1.0, 1.0))
        elbow = min(elbow, 2.9) * (1.0 if q[1] >= 0.0 else -1.0)
        shoulder = np.arctan2(base[1], base[0]) - elbow / 2.0  # equal link lengths: the triangle is isosceles
        wrist = np.clip(_wrap(angle - shoulder - elbow), -2.9, 2.9)
        err = np.array([_wrap(shoulder - q[0]), elbow - q[1], wrist - q[2]])
        qvel_des = np.clip(10.0 * err, -max_speed, max_speed)
        return self.joint_velocity_control(qvel_des, self.env.arm_dofs, 20.0)

    def _contact_point(self, mode: int) -> np.ndarray:
        """:return: (2,) world position of the mode's contact point"""
        point, _ = STRIKE_MODES[mode]
        return self.data.site_xpos[self.env._stick_base, :2] + _rotation(float(self.data.qpos[:3].sum())) @ point

    def _approach_waypoint(self, ball: np.ndarray, pre: np.ndarray, direction: np.ndarray) -> np.ndarray:
        """
        :return: (2,) where the contact point heads during the approach: the point behind the puck, or a via point
            beside the puck when the straight way there would pass through the puck
        """
        assert self.mode is not None
        contact = self._contact_point(self.mode)
        segment = pre - contact
        s = np.clip(np.dot(ball - contact, segment) / max(np.dot(segment, segment), 1e-12), 0.0, 1.0)
        if np.linalg.norm(contact + s * segment - ball) > BALL_RADIUS + self.CLEARANCE:
            return pre
        normal = np.array([-direction[1], direction[0]])
        side = 1.0 if np.dot(contact - ball, normal) >= 0.0 else -1.0
        return ball - 0.05 * direction + side * self.VIA_OFFSET * normal

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """:param obs: (19,) observation (unused: the controller reads the env's MuJoCo data) :return: (3,) action"""
        env = self.env
        ball, target = self.data.qpos[3:5].copy(), self.data.qpos[5:7].copy()
        ball_speed = np.linalg.norm(self.data.qvel[3:5])
        to_target = target - ball
        dist = float(np.linalg.norm(to_target))
        direction = to_target / max(dist, 1e-9)
        # Phase transitions.
        if dist < env.success_distance:
            self.phase = "hold"
        elif self.phase == "hold" and dist > 2.0 * env.success_distance and ball_speed < 0.05:
            # Only a puck well off the target is struck again: a new approach risks knocking it further.
            self.phase, self.mode = "approach", None
        elif (
            self.phase == "strike"
            and self.mode is not None
            and np.linalg.norm(self._contact_point(self.mode) - (ball - BALL_RADIUS * direction)) > 0.04
        ):
            # The puck left the stick (a miss, or a push that went astray): line up behind it again.
            self.phase, self.mode = "approach", None
        pre = ball - (BALL_RADIUS + self.PRE_DISTANCE) * direction
        goal = target - BALL_RADIUS * direction
        if self.phase == "approach":
            if self.mode is None:
                reach = [self._stroke_reach(m, pre, goal, direction) for m in range(len(STRIKE_MODES))]
                self.mode = int(np.argmax(reach))
            _, offset = STRIKE_MODES[self.mode]
            angle_err = _wrap(float(np.arctan2(direction[1], direction[0])) + offset - self.data.qpos[:3].sum())
            if np.linalg.norm(self._contact_point(self.mode) - pre) < 0.01 and abs(angle_err) < 0.15:
                self.phase = "strike"
        if self.phase == "approach":
            assert self.mode is not None  # chosen above
            u = self._drive(self.mode, self._approach_waypoint(ball, pre, direction), direction, max_speed=4.0)
        elif self.phase == "strike":
            assert self.mode is not None  # strike follows an approach, which chose the mode
            # A carrot ahead of the stick along the puck-target line: the stick drives the puck straight at the
            # target, faster the further it is, and comes to rest touching it when the puck is on the target.
            carrot = ball + (min(self.STROKE_LEAD, dist) - BALL_RADIUS) * direction
            u = self._drive(self.mode, carrot, direction, max_speed=6.0)
        else:
            u = self.joint_velocity_control(np.zeros(3), env.arm_dofs, 20.0)
        return np.clip(u, -1.0, 1.0).astype(np.float32)
