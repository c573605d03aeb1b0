"""Statistics of evaluation curves: best / final returns, steps to within 5% of a best, and IQM intervals (rliable)."""

import functools
import math
import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np

from .readers import Curve
from .settings import BOOTSTRAP_SEED


def within_5_percent(best: float) -> float:
    """
    :param best: a best return
    :return: the return 5% short of ``best`` (returns may be negative: 5% of its magnitude)
    """
    return best - 0.05 * abs(best)


def best_return(curve: Curve) -> float:
    """
    :param curve: one seed's evaluation curve
    :return: the best evaluation return of the curve (NaN if none is finite)
    """
    finite = curve.returns[np.isfinite(curve.returns)]
    return float(finite.max()) if len(finite) else math.nan


def final_return(curve: Curve) -> float:
    """
    :param curve: one seed's evaluation curve
    :return: the last evaluation return (NaN after a divergence)
    """
    return float(curve.returns[-1]) if len(curve.returns) else math.nan


def first_reaching(curve: Curve, threshold: float) -> float:
    """
    :param curve: one seed's evaluation curve
    :param threshold: a return (NaN: none)
    :return: the steps at the curve's first evaluation with a return >= ``threshold`` (NaN if none, or no threshold)
    """
    if not math.isfinite(threshold):
        return math.nan
    reached = np.flatnonzero(curve.returns >= threshold)
    return float(curve.steps[reached[0]]) if len(reached) else math.nan


def steps_to_own_best(curve: Curve) -> float:
    """
    :param curve: one seed's evaluation curve
    :return: the steps at the first evaluation within 5% of the curve's own best (NaN if it has no finite return)
    """
    return first_reaching(curve, within_5_percent(best_return(curve)))


@functools.lru_cache(maxsize=1)
def load_rliable() -> tuple[Any, Any, str | None]:
    """:return: (rliable.library, rliable.metrics, None), or (None, None, why rliable cannot be imported)"""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            from rliable import library, metrics
    except Exception as error:  # ImportError, or arch < 8 failing on pandas >= 3 (TypeError)
        return None, None, f"{type(error).__name__}: {error}"
    return library, metrics, None


def iqm_interval(scores: Sequence[float], reps: int) -> tuple[float, float, float] | None:
    """
    Interquartile mean across seeds with a stratified-bootstrap 95% confidence interval (rliable, percentile method,
    a fixed seed per call, so the result does not depend on what else the page computes).

    :param scores: one score per seed (non-finite ones are left out)
    :param reps: bootstrap replications
    :return: (IQM, lower, upper), or None when rliable is unavailable or no score is finite
    """
    library, metrics, _ = load_rliable()
    values = np.array([s for s in scores if math.isfinite(s)], dtype=np.float64)
    if library is None or len(values) == 0:
        return None
    # rliable 1.2's StratifiedBootstrap draws its resampling indices from NumPy's global generator (update_indices
    # calls np.random.choice) and ignores random_state there: seed the global generator for the call, then restore it.
    global_state = np.random.get_state()
    np.random.seed(BOOTSTRAP_SEED)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # arch's FutureWarning about random_state, which rliable passes
            points, intervals = library.get_interval_estimates(
                {"x": values.reshape(-1, 1)},
                lambda x: np.array([metrics.aggregate_iqm(x)]),
                reps=reps,
                confidence_interval_size=0.95,
                random_state=np.random.RandomState(BOOTSTRAP_SEED),
            )
    finally:
        np.random.set_state(global_state)
    return float(points["x"][0]), float(intervals["x"][0, 0]), float(intervals["x"][1, 0])
