"""Trajectory optimisation and controllers on a :class:`~sb3_naf.dynamics.DynamicsModel` (appendix 1.1)."""

from sb3_naf.control.ilqg import ILQG, ILQGResult, LinearGaussianController

__all__ = ["ILQG", "ILQGResult", "LinearGaussianController"]
