"""Dynamics models behind one interface (:class:`DynamicsModel`): the true MuJoCo simulator (:class:`MujocoModel`)."""

from sb3_naf.dynamics.base import DynamicsModel, RewardExpansion, StepResult
from sb3_naf.dynamics.mujoco_model import MujocoModel

__all__ = ["DynamicsModel", "MujocoModel", "RewardExpansion", "StepResult"]
