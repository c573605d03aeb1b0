"""
Pure tensor functions of Normalized Advantage Functions (Gu et al. 2016, Sec. 4).

Everything here works on batches and has no state, so it can be tested on random tensors:

    Q(x, u) = V(x) + A(x, u),   A(x, u) = -1/2 (u - mu(x))^T P(x) (u - mu(x)),   P(x) = L(x) L(x)^T

with ``L`` lower-triangular and a strictly positive diagonal, hence ``P`` positive definite and
``argmax_u Q(x, u) = mu(x)``, which makes the Bellman target need only the target network's ``V``.
"""

import torch as th


def tril_indices(action_dim: int, device: th.device | str = "cpu") -> tuple[th.Tensor, th.Tensor]:
    """
    Flat indices (row * n + col) of the diagonal and of the strictly lower triangle of an ``n x n`` matrix.

    :param action_dim: ``n``
    :param device: device of the returned index tensors
    :return: ``(diag_idx, offdiag_idx)`` of shapes ``n`` and ``n (n - 1) / 2``
    """
    rows, cols = th.tril_indices(action_dim, action_dim, offset=-1, device=device)
    diag = th.arange(action_dim, device=device)
    return diag * action_dim + diag, rows * action_dim + cols


def build_cholesky(
    log_diag: th.Tensor,
    off_diag: th.Tensor,
    diag_idx: th.Tensor,
    offdiag_idx: th.Tensor,
    log_diag_min: float = -10.0,
    log_diag_max: float = 5.0,
) -> th.Tensor:
    """
    Assemble the lower-triangular factor ``L`` of the precision from the network's ``n (n + 1) / 2`` outputs.

    The diagonal is ``exp(clamp(log_diag))``: strictly positive, so ``P = L L^T`` is positive definite, and
    clamped before the exponential because an unbounded ``exp`` is how other NAF implementations produced NaN
    (keras-rl #28, coach #357).

    :param log_diag: unconstrained diagonal outputs, shape ``B x n``
    :param off_diag: free strictly-lower entries, shape ``B x n(n-1)/2``
    :param diag_idx: flat diagonal indices from :func:`tril_indices`
    :param offdiag_idx: flat strictly-lower indices from :func:`tril_indices`
    :param log_diag_min: lower clamp of the log-diagonal
    :param log_diag_max: upper clamp of the log-diagonal
    :return: ``L``, shape ``B x n x n``
    """
    batch_size, n = log_diag.shape
    flat = log_diag.new_zeros(batch_size, n * n)
    flat = flat.index_copy(1, diag_idx, th.exp(th.clamp(log_diag, log_diag_min, log_diag_max)))
    if off_diag.shape[1] > 0:
        flat = flat.index_copy(1, offdiag_idx, off_diag)
    return flat.view(batch_size, n, n)


def precision_from_cholesky(chol: th.Tensor) -> th.Tensor:
    """
    ``P = L L^T`` as a batched matrix product (never the element-wise ``L * L^T`` of other NAF implementations).

    :param chol: ``L``, shape ``B x n x n``
    :return: ``P``, shape ``B x n x n``, symmetric positive definite
    """
    return chol @ chol.transpose(-1, -2)


def advantage(actions: th.Tensor, mu: th.Tensor, chol: th.Tensor) -> th.Tensor:
    """
    ``A(x, u) = -1/2 (u - mu)^T L L^T (u - mu) = -1/2 ||L^T (u - mu)||^2``.

    Computing ``L^T (u - mu)`` avoids forming ``P`` and keeps ``A <= 0`` exactly.

    :param actions: ``u`` in the scaled ``[-1, 1]`` space, shape ``B x n``
    :param mu: ``mu(x)``, shape ``B x n``
    :param chol: ``L(x)``, shape ``B x n x n``
    :return: ``A``, shape ``B x 1``
    """
    delta = (actions - mu).unsqueeze(-1)  # B x n x 1
    projected = chol.transpose(-1, -2) @ delta  # B x n x 1
    return -0.5 * projected.square().sum(dim=(1, 2)).unsqueeze(-1)


def td_target(rewards: th.Tensor, dones: th.Tensor, discounts: th.Tensor | float, next_values: th.Tensor) -> th.Tensor:
    """
    Algorithm 1's target ``y = r + gamma_eff (1 - done) V'(x')``.

    ``dones`` must already exclude time-limit truncations (SB3's buffers return ``done * (1 - timeout)``):
    a truncated transition bootstraps from ``V'(x')``, a terminal one does not. Other NAF implementations used
    ``r + gamma * mask + V'`` (ikostrikov) or no mask at all (carpedm20). ``discounts`` is ``gamma ** k`` from SB3's
    n-step buffer.

    :param rewards: shape ``B x 1``
    :param dones: 1.0 for true terminations, shape ``B x 1``
    :param discounts: ``gamma`` or per-sample ``gamma ** k``, shape ``B x 1``
    :param next_values: ``V'(x')`` of the target network, shape ``B x 1``
    :return: ``y``, shape ``B x 1`` (no gradient flows into ``next_values``)
    """
    return rewards + (1.0 - dones) * discounts * next_values.detach()


def mu_saturation_penalty(mu_preact: th.Tensor, threshold: float) -> th.Tensor:
    """
    Penalty keeping the pre-tanh activation of ``mu`` where tanh still passes gradient.

    ``mu = tanh(z)``: once ``|z|`` is large, ``dA/dz = dA/dmu * (1 - mu^2)`` vanishes and ``mu`` is stuck
    at the bound for good, even when the optimum moves inside. The penalty,
    ``mean over the batch of sum_i relu(|z_i| - threshold)^2``, is zero in the useful range (``threshold = 3``
    still allows ``|mu| = 0.995``) and pulls ``z`` back outside it. It sums over the ``n`` action dimensions
    (a per-dimension weight): each saturated dimension gets the same restoring gradient whatever ``n``, where a
    mean over dimensions would weaken it ``1/n``.

    :param mu_preact: ``z``, shape ``B x n``
    :param threshold: ``|z|`` above which the penalty applies
    :return: scalar penalty (``NAF`` multiplies it by ``mu_penalty_coef``)
    """
    return th.relu(mu_preact.abs() - threshold).square().sum(dim=1).mean()
