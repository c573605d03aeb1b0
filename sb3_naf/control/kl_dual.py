"""
Dual search of the KL-constrained iLQG step (:mod:`sb3_naf.control.kl_ilqg`; Levine & Abbeel 2014, Sec. 3): the
multiplier eta of the KL constraint at which the KL between the eta-solution and the previous controller is epsilon,
within a relative tolerance. The caller supplies the solution at an eta (backward pass, forward pass, KL) as a
callable; this module only searches log eta: a secant step on log KL against log eta inside a bracket, geometric
bisection as the fallback (cbfinn/gps instead: a bracketing line search on the dual).
"""

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from sb3_naf.control.linear_gaussian import LinearGaussianController, LinearGaussianForward


class EtaCandidate(NamedTuple):
    """The solution of the KL-constrained step at one eta."""

    #: the Lagrange multiplier
    eta: float
    #: the new controller, around its own predicted mean trajectory
    controller: LinearGaussianController
    #: its closed-form trajectory distribution under the dynamics
    forward: LinearGaussianForward
    #: sum_t E_{x_t ~ p}[KL(p(u | x_t) || p_bar(u | x_t))]
    kl: float


class DualSearch(NamedTuple):
    """Outcome of :func:`dual_search`."""

    #: the solution within the tolerance, or at eta_min with the constraint inactive; ``None`` when none was found
    accepted: EtaCandidate | None
    #: every feasible solution evaluated, in order
    candidates: list[EtaCandidate]
    #: ``accepted`` is not ``None``
    converged: bool
    #: how the search ended (empty when ``infeasible_at_eta_max``)
    message: str
    #: backward passes run
    n_iter: int
    #: log of the last eta tried (of the next one to try when the search ran out of iterations)
    log_eta: float
    #: no negative-definite Q~_uu at eta_max: the step fails
    infeasible_at_eta_max: bool


def _secant_step(log_eta: float, g: float, points: list[tuple[float, float]]) -> float:
    """
    Secant step on g = log KL - log epsilon against log eta through the last two feasible ``points``; with one point,
    or a non-negative secant slope, the slope -2 of the large-eta model KL ~ eta^-2 (the new controller deviates from
    p_bar by O(1 / eta)). The step is limited to a factor 1e6 in eta.

    :param log_eta: the current log eta, whose g is ``g``
    :param g: log KL - log epsilon at ``log_eta``
    :param points: feasible (log eta, g) so far, the current one last
    :return: the proposed log eta
    """
    slope = -2.0
    if len(points) >= 2:
        (l0, g0), (l1, g1) = points[-2], points[-1]
        if l1 != l0 and (g1 - g0) / (l1 - l0) < 0:
            slope = (g1 - g0) / (l1 - l0)
    return log_eta - float(np.clip(g / slope, -np.log(1e6), np.log(1e6)))


def _keep_in_bracket(proposal: float, lo: float | None, hi: float | None) -> float:
    """
    A proposed log eta kept inside the bracket: the geometric bisection when it is not strictly inside [lo, hi]
    (with a margin of 1% of the width), a factor 10 beyond a one-sided bound it does not clear.

    :param proposal: proposed log eta
    :param lo: largest log eta known to be too small, or ``None``
    :param hi: smallest log eta known to be too large, or ``None``
    """
    if lo is not None and hi is not None:
        width = hi - lo
        if not (lo + 0.01 * width < proposal < hi - 0.01 * width):
            return 0.5 * (lo + hi)
    elif lo is not None and proposal <= lo:
        return lo + np.log(10.0)
    elif hi is not None and proposal >= hi:
        return hi - np.log(10.0)
    return proposal


def closest_candidate(candidates: list[EtaCandidate], epsilon: float) -> EtaCandidate:
    """When no eta met the tolerance: the largest KL within the bound, else the smallest KL above it."""
    inside = [c for c in candidates if c.kl <= epsilon]
    return max(inside, key=lambda c: c.kl) if inside else min(candidates, key=lambda c: c.kl)


def dual_search(
    evaluate: Callable[[float], EtaCandidate | None],
    epsilon: float,
    eta: float,
    eta_min: float,
    eta_max: float,
    kl_tolerance: float,
    max_iterations: int,
) -> DualSearch:
    """
    Search for the multiplier eta with ``|KL - epsilon| <= kl_tolerance * epsilon``, in log eta. KL decreases with
    eta: a secant step on log KL against log eta through the last two feasible points (:func:`_secant_step`), kept
    inside the bracket [eta too small, eta too large] with a geometric bisection as the fallback
    (:func:`_keep_in_bracket`); an infeasible eta is multiplied by 10 until a bracket exists. KL < epsilon at eta_min
    means the constraint is inactive (accepted); KL > epsilon at eta_max, no feasible solution at eta_max or
    ``max_iterations`` evaluations end the search without an accepted solution.

    :param evaluate: eta -> the solution at eta (:meth:`KLConstrainedILQG._evaluate`), ``None`` when infeasible (no
        negative-definite Q~_uu: eta too small)
    :param epsilon: the KL bound
    :param eta: the first eta tried (clipped to [eta_min, eta_max])
    :param eta_min: smallest eta
    :param eta_max: largest eta
    :param kl_tolerance: relative tolerance on the KL, in (0, 1)
    :param max_iterations: evaluations (backward passes) at most
    :return: the accepted candidate (or ``None``), every feasible candidate and how the search ended
    """
    log_min, log_max = np.log(eta_min), np.log(eta_max)
    log_eta = float(np.clip(np.log(eta), log_min, log_max))
    lo: float | None = None  # largest log eta known to be too small (KL > epsilon, or no PD solution)
    hi: float | None = None  # smallest log eta known to be too large (KL < epsilon)
    points: list[tuple[float, float]] = []  # feasible (log eta, log KL - log epsilon)
    candidates: list[EtaCandidate] = []
    n_iter = 0
    while n_iter < max_iterations:
        n_iter += 1
        candidate = evaluate(float(np.exp(log_eta)))
        if candidate is None:
            if log_eta >= log_max:
                return DualSearch(None, candidates, False, "", n_iter, log_eta, True)
            lo = log_eta if lo is None else max(lo, log_eta)
            proposal = log_eta + np.log(10.0) if hi is None else 0.5 * (lo + hi)
        else:
            candidates.append(candidate)
            kl = candidate.kl
            if abs(kl - epsilon) <= kl_tolerance * epsilon:
                message = f"KL {kl:.4g} within {kl_tolerance:g} epsilon of epsilon={epsilon:.4g}"
                return DualSearch(candidate, candidates, True, message, n_iter, log_eta, False)
            if kl < epsilon and log_eta <= log_min:
                message = f"constraint inactive: KL {kl:.4g} < epsilon={epsilon:.4g} at eta_min={eta_min:g}"
                return DualSearch(candidate, candidates, True, message, n_iter, log_eta, False)
            if kl > epsilon and log_eta >= log_max:
                message = f"KL {kl:.4g} > epsilon={epsilon:.4g} even at eta_max={eta_max:g}"
                return DualSearch(None, candidates, False, message, n_iter, log_eta, False)
            g = np.log(max(kl, 1e-300)) - np.log(epsilon)
            if kl > epsilon:
                lo = log_eta if lo is None else max(lo, log_eta)
            else:
                hi = log_eta if hi is None else min(hi, log_eta)
            points.append((log_eta, float(g)))
            proposal = _secant_step(log_eta, g, points)
        log_eta = float(np.clip(_keep_in_bracket(proposal, lo, hi), log_min, log_max))
    message = f"no eta with KL within {kl_tolerance:g} epsilon of epsilon in {n_iter} backward passes"
    return DualSearch(None, candidates, False, message, n_iter, log_eta, False)
