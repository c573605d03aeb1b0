"""
Trajectory optimisation and controllers on a :class:`~sb3_naf.dynamics.DynamicsModel` (appendix 1.1, 1.5), and the
KL-constrained iLQG step on learned time-varying linear-Gaussian dynamics (Sec. 5.3; Levine & Abbeel 2014).
"""

from sb3_naf.control.controller_fit import fit_linear_gaussian_controller
from sb3_naf.control.ilqg import ILQG, ILQGResult
from sb3_naf.control.kl_ilqg import KLConstrainedILQG, KLStepResult
from sb3_naf.control.linear_gaussian import LinearGaussianController, initial_controller
from sb3_naf.control.mpc import MPCController

__all__ = [
    "ILQG",
    "ILQGResult",
    "KLConstrainedILQG",
    "KLStepResult",
    "LinearGaussianController",
    "MPCController",
    "fit_linear_gaussian_controller",
    "initial_controller",
]
