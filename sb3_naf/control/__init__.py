"""Trajectory optimisation and controllers on a :class:`~sb3_naf.dynamics.DynamicsModel` (appendix 1.1, 1.5)."""

from sb3_naf.control.ilqg import ILQG, ILQGResult, LinearGaussianController
from sb3_naf.control.mpc import MPCController

__all__ = ["ILQG", "ILQGResult", "LinearGaussianController", "MPCController"]
