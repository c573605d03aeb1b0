"""
Time-varying linear-Gaussian (TVLG) dynamics on observations, fitted on N time-aligned episodes (Sec. 5.3 of Gu et al.
2016, "Continuous Deep Q-Learning with Model-based Acceleration"; Levine & Abbeel 2014, "Learning Neural Network
Policies with Guided Policy Search under Unknown Dynamics"), behind the :class:`~sb3_naf.dynamics.DynamicsModel`
interface:

    x_{t+1} ~ N(F_t [x_t; u_t] + f_t, Sigma_t),  t = 0..T-1.

At each t a joint Gaussian over y = [x_t; u_t; x_{t+1}] is fitted to the episodes valid at t and conditioned on
[x_t; u_t]. With fewer episodes than dimensions (N < dx + du + 1) that fit is rank-deficient, so a Normal-inverse-
Wishart prior fitted on all transitions pooled over t (one Gaussian, or a Gaussian mixture whose responsibilities
follow the points at t) is added with about one pseudo-sample, plus a small ridge (Levine & Abbeel 2014).

The model's state is the observation with its time index appended, [x, t] (``state_dim = obs_dim + 1``); deviations
and Jacobians ignore the time entry (``tangent_dim = obs_dim``). Actions are in the env's units.

The package: :mod:`~sb3_naf.dynamics.tvlg.gaussian` (the Gaussian algebra and the mixture prior),
:mod:`~sb3_naf.dynamics.tvlg.reward_fit` (the quadratic reward fit), :mod:`~sb3_naf.dynamics.tvlg.fit` (the fit,
:meth:`TVLGModel.fit`), :mod:`~sb3_naf.dynamics.tvlg.persistence` (its save file) and
:mod:`~sb3_naf.dynamics.tvlg.model` (:class:`TVLGModel`).
"""

from sb3_naf.dynamics.tvlg.gaussian import condition_gaussian, fit_gaussian_mixture, make_positive_definite
from sb3_naf.dynamics.tvlg.model import PRIORS, ObservationRewardFn, ObservationTerminationFn, TVLGModel, no_terminations
from sb3_naf.dynamics.tvlg.persistence import SAVE_FORMAT
from sb3_naf.dynamics.tvlg.reward_fit import fit_quadratic_reward

__all__ = [
    "PRIORS",
    "SAVE_FORMAT",
    "ObservationRewardFn",
    "ObservationTerminationFn",
    "TVLGModel",
    "condition_gaussian",
    "fit_gaussian_mixture",
    "fit_quadratic_reward",
    "make_positive_definite",
    "no_terminations",
]
