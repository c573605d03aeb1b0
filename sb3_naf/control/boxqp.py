"""
Box-constrained quadratic programme of the iLQG feed-forward term (Tassa et al. 2014, "Control-Limited Differential
Dynamic Programming"): a port of the projected-Newton solver ``boxQP.m`` of Tassa's MATLAB iLQG code.
"""

import numpy as np


def box_qp(
    H: np.ndarray,
    g: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    x0: np.ndarray,
    max_iter: int = 100,
    min_grad: float = 1e-8,
    min_rel_improve: float = 1e-8,
    step_dec: float = 0.6,
    min_step: float = 1e-22,
    armijo: float = 0.1,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """
    Projected-Newton solver of min_x 1/2 x^T H x + g^T x s.t. lower <= x <= upper (Tassa et al. 2014, ``boxQP.m``),
    in cost form (H positive definite). The defaults of the solver options are ``boxQP.m``'s (maxIter, minGrad,
    minRelImprove, stepDec, minStep, Armijo).

    :param H: (m, m) symmetric positive definite
    :param g: (m,)
    :param lower: (m,) may contain -inf
    :param upper: (m,) may contain +inf
    :param x0: (m,) warm start (clamped to the box)
    :param max_iter: iteration limit
    :param min_grad: stop when the norm of the gradient on the free dimensions is below this
    :param min_rel_improve: stop when an iteration improves the value by less than this times |value|
    :param step_dec: factor of the Armijo backtracking step
    :param min_step: stop when the step falls below this
    :param armijo: accepted fraction of the linear improvement
    :return: x (m,), free (m,) bool mask of the dimensions not clamped at the solution, and the Cholesky factor
        (n_free, n_free) of H[free][:, free] (``None`` when it is not positive definite: the QP failed)
    """
    x = np.clip(x0, lower, upper)
    value = float(x @ g + 0.5 * x @ H @ x)
    for iteration in range(max_iter):
        grad = g + H @ x
        clamped = ((x <= lower) & (grad > 0)) | ((x >= upper) & (grad < 0))
        free = ~clamped
        if not free.any():
            break
        H_ff = H[np.ix_(free, free)]
        try:
            np.linalg.cholesky(H_ff)
        except np.linalg.LinAlgError:
            return x, free, None
        if np.linalg.norm(grad[free]) < min_grad:
            break
        # Newton step on the free dimensions, the clamped ones held fixed
        grad_clamped = g + H @ (x * clamped)
        search = np.zeros_like(x)
        search[free] = -np.linalg.solve(H_ff, grad_clamped[free]) - x[free]
        sdotg = float(search @ grad)
        if sdotg >= 0:  # no descent direction left (only at the solution, up to round-off)
            break
        # Armijo line search along the projected path
        step = 1.0
        x_new = np.clip(x + step * search, lower, upper)
        value_new = float(x_new @ g + 0.5 * x_new @ H @ x_new)
        while (value_new - value) / (step * sdotg) < armijo:
            step *= step_dec
            if step < min_step:
                break
            x_new = np.clip(x + step * search, lower, upper)
            value_new = float(x_new @ g + 0.5 * x_new @ H @ x_new)
        if step < min_step:
            break
        improvement = value - value_new
        x, value = x_new, value_new
        if iteration > 0 and improvement < min_rel_improve * abs(value):
            break
    # free set and factor at the returned point
    grad = g + H @ x
    free = ~(((x <= lower) & (grad > 0)) | ((x >= upper) & (grad < 0)))
    if not free.any():
        return x, free, np.zeros((0, 0))
    try:
        chol = np.linalg.cholesky(H[np.ix_(free, free)])
    except np.linalg.LinAlgError:
        return x, free, None
    return x, free, chol
