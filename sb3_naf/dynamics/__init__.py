"""
Dynamics models behind one interface (:class:`DynamicsModel`): the true MuJoCo simulator (:class:`MujocoModel`) and a
learned probabilistic ensemble on observations (:class:`EnsembleModel`), and learned time-varying linear-Gaussian
models on observations (:class:`TVLGModel`).
"""

from sb3_naf.dynamics.base import (
    BufferFittedModel,
    DynamicsModel,
    ImaginationStarts,
    ImaginedRollouts,
    LearnedDynamicsModel,
    RewardExpansion,
    StepResult,
)
from sb3_naf.dynamics.ensemble import EnsembleModel
from sb3_naf.dynamics.mujoco_model import MujocoModel
from sb3_naf.dynamics.tvlg import TVLGModel

__all__ = [
    "BufferFittedModel",
    "DynamicsModel",
    "EnsembleModel",
    "ImaginationStarts",
    "ImaginedRollouts",
    "LearnedDynamicsModel",
    "MujocoModel",
    "RewardExpansion",
    "StepResult",
    "TVLGModel",
]
