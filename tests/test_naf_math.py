"""The NAF maths (Gu et al. 2016, Sec. 4) on random tensors, and how train() uses it."""

import copy

import numpy as np
import pytest
import torch as th
from envs import BanditEnv, SpaceEnv
from gymnasium import spaces
from stable_baselines3.common.buffers import NStepReplayBuffer, ReplayBuffer
from torch.autograd.functional import hessian

import sb3_naf.naf.naf as naf_module
from sb3_naf import NAF
from sb3_naf.common.naf_math import (
    advantage,
    build_cholesky,
    mu_saturation_penalty,
    precision_from_cholesky,
    td_target,
    tril_indices,
)

ACTION_DIMS = [1, 2, 3, 5]
NET_ARCHS = [[32, 32], {"v": [16], "mu": [16, 16], "l": [8]}]


def random_cholesky(batch_size: int, n: int, seed: int = 0) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
    gen = th.Generator().manual_seed(seed)
    log_diag = th.randn(batch_size, n, generator=gen, dtype=th.float64)
    off_diag = th.randn(batch_size, n * (n - 1) // 2, generator=gen, dtype=th.float64)
    diag_idx, offdiag_idx = tril_indices(n)
    return build_cholesky(log_diag, off_diag, diag_idx, offdiag_idx), log_diag, off_diag


def make_naf(action_dim: int = 2, net_arch=None, obs_dim: int = 3, terminate_prob: float = 0.0, **kwargs) -> NAF:
    env = SpaceEnv(
        spaces.Box(-1, 1, (obs_dim,), np.float32), spaces.Box(-1, 1, (action_dim,), np.float32), terminate_prob=terminate_prob
    )
    policy_kwargs = {"net_arch": net_arch if net_arch is not None else [32, 32]}
    policy_kwargs.update(kwargs.pop("policy_kwargs", {}))
    return NAF("MlpPolicy", env, policy_kwargs=policy_kwargs, seed=0, **kwargs)


@pytest.mark.parametrize("n", ACTION_DIMS)
def test_tril_indices(n):
    diag_idx, offdiag_idx = tril_indices(n)
    rows, cols = diag_idx // n, diag_idx % n
    assert th.equal(rows, cols) and th.equal(rows, th.arange(n))
    rows, cols = offdiag_idx // n, offdiag_idx % n
    assert len(offdiag_idx) == n * (n - 1) // 2
    assert th.all(rows > cols)
    assert len(set(offdiag_idx.tolist())) == len(offdiag_idx)


@pytest.mark.parametrize("n", ACTION_DIMS)
def test_cholesky_lower_triangular_positive_diagonal(n):
    chol, log_diag, off_diag = random_cholesky(64, n)
    assert chol.shape == (64, n, n)
    # Nothing above the diagonal
    assert th.all(th.triu(chol, diagonal=1) == 0)
    # Diagonal = exp(log-diagonal) > 0
    diag = th.diagonal(chol, dim1=-2, dim2=-1)
    assert th.all(diag > 0)
    th.testing.assert_close(diag, th.exp(log_diag))
    # Every free output lands in exactly one strictly-lower slot
    rows, cols = th.tril_indices(n, n, offset=-1)
    lower = chol[:, rows, cols]
    th.testing.assert_close(lower.sort(dim=1).values, off_diag.sort(dim=1).values)


@pytest.mark.parametrize("bounds", [(-10.0, 5.0), (-2.0, 1.0)])
def test_log_diag_clamp(bounds):
    log_diag = th.tensor([[-1e4, 1e4, 0.5], [-3.0, 80.0, -0.5]])
    diag_idx, offdiag_idx = tril_indices(3)
    chol = build_cholesky(log_diag, th.zeros(2, 3), diag_idx, offdiag_idx, *bounds)
    diag = th.diagonal(chol, dim1=-2, dim2=-1)
    assert th.all(th.isfinite(chol))
    th.testing.assert_close(diag, th.exp(log_diag.clamp(*bounds)))
    assert th.all(diag >= np.exp(bounds[0]) * (1 - 1e-6))
    assert th.all(diag <= np.exp(bounds[1]) * (1 + 1e-6))


def test_log_diag_bounds_in_network(randomize_params, obs_batch):
    # Huge weights would make exp() overflow without the clamp
    model = make_naf(action_dim=3, policy_kwargs={"log_diag_bounds": (-1.0, 1.0)})
    randomize_params(model.policy.naf_net, scale=50.0)
    obs = obs_batch(model.observation_space, 64)
    diag = th.diagonal(model.policy.cholesky(obs), dim1=-2, dim2=-1)
    assert th.all(th.isfinite(diag))
    assert diag.min() >= np.exp(-1.0) * (1 - 1e-5)
    assert diag.max() <= np.exp(1.0) * (1 + 1e-5)
    # The clamp is active on both sides for such weights (otherwise this test checks nothing)
    assert np.isclose(diag.min().item(), np.exp(-1.0), rtol=1e-5)
    assert np.isclose(diag.max().item(), np.exp(1.0), rtol=1e-5)


@pytest.mark.parametrize("n", ACTION_DIMS)
def test_precision_positive_definite_matrix_product(n):
    chol, _, _ = random_cholesky(64, n, seed=1)
    precision = precision_from_cholesky(chol)
    assert precision.shape == (64, n, n)
    th.testing.assert_close(precision, precision.transpose(-1, -2))
    assert th.all(th.linalg.eigvalsh(precision) > 0)
    # P = L L^T as a matrix product, computed independently
    expected = np.einsum("bik,bjk->bij", chol.numpy(), chol.numpy())
    np.testing.assert_allclose(precision.numpy(), expected, rtol=1e-10, atol=1e-12)
    if n > 1:
        # ... which is not the element-wise product of other NAF implementations
        assert not th.allclose(precision, chol * chol.transpose(-1, -2))


@pytest.mark.parametrize("n", ACTION_DIMS)
def test_advantage_is_quadratic_form(n):
    chol, _, _ = random_cholesky(32, n, seed=2)
    gen = th.Generator().manual_seed(3)
    mu = th.rand(32, n, generator=gen, dtype=th.float64) * 2 - 1
    actions = th.rand(32, n, generator=gen, dtype=th.float64) * 2 - 1
    adv = advantage(actions, mu, chol)
    assert adv.shape == (32, 1)
    # -1/2 (u - mu)^T P (u - mu), with P formed explicitly, in numpy
    delta = (actions - mu).numpy()
    precision = np.einsum("bik,bjk->bij", chol.numpy(), chol.numpy())
    expected = -0.5 * np.einsum("bi,bij,bj->b", delta, precision, delta)
    np.testing.assert_allclose(adv.squeeze(1).numpy(), expected, rtol=1e-10, atol=1e-12)
    assert th.all(adv < 0)
    assert th.all(advantage(mu, mu, chol) == 0)


@pytest.mark.parametrize("net_arch", NET_ARCHS)
@pytest.mark.parametrize("action_dim", [1, 3])
def test_network_q_is_maximised_at_mu(net_arch, action_dim, randomize_params, obs_batch):
    model = make_naf(action_dim=action_dim, net_arch=net_arch)
    policy = model.policy
    randomize_params(policy.naf_net)
    obs = obs_batch(model.observation_space, 64)
    with th.no_grad():
        out = policy.naf_net(obs)
        assert out.value.shape == (64, 1)
        assert out.mu.shape == out.mu_preact.shape == (64, action_dim)
        assert out.chol.shape == (64, action_dim, action_dim)
        assert th.all(out.mu.abs() < 1)
        th.testing.assert_close(out.mu, th.tanh(out.mu_preact))
        # The randomised network is not trivially centred
        assert out.mu.abs().max() > 0.1
        # Q(x, mu(x)) = V(x)
        th.testing.assert_close(policy.q_value(obs, out.mu), out.value)
        th.testing.assert_close(policy.value(obs), out.value)
        # Q(x, u) < V(x) elsewhere
        for seed in range(5):
            actions = th.rand(64, action_dim, generator=th.Generator().manual_seed(seed)) * 2 - 1
            q_values = policy.q_value(obs, actions)
            assert q_values.shape == (64, 1)
            assert th.all(q_values < out.value)
        # The single-head methods agree with the full forward pass
        th.testing.assert_close(policy.naf_net.mu(obs), out.mu)
        th.testing.assert_close(policy.cholesky(obs), out.chol)
        th.testing.assert_close(policy.precision(obs), out.chol @ out.chol.transpose(-1, -2))
        th.testing.assert_close(policy._predict(obs), out.mu)


@pytest.mark.parametrize("net_arch", NET_ARCHS)
def test_initialisation_is_centred(net_arch, obs_batch):
    """Small final layers: mu starts near 0 (away from tanh's flat tails) and L near the identity."""
    model = make_naf(action_dim=3, net_arch=net_arch)
    obs = obs_batch(model.observation_space, 64)
    with th.no_grad():
        out = model.policy.naf_net(obs)
    assert out.mu.abs().max() < 0.1
    th.testing.assert_close(out.chol, th.eye(3).expand(64, 3, 3), atol=0.1, rtol=0)


@pytest.mark.parametrize("net_arch", NET_ARCHS)
def test_cholesky_depends_on_state_only(net_arch, randomize_params, obs_batch):
    """Q is exactly quadratic in u with Hessian -P(x), the same for every action (L takes no action input)."""
    model = make_naf(action_dim=3, net_arch=net_arch)
    policy = model.policy
    randomize_params(policy.naf_net, seed=4)
    obs = obs_batch(model.observation_space, 1, seed=5)
    precision = policy.precision(obs).detach()[0]
    assert not th.allclose(precision, th.diag(th.diagonal(precision)))  # off-diagonal terms are exercised
    gen = th.Generator().manual_seed(6)
    hessians = []
    for _ in range(3):
        action = th.rand(1, 3, generator=gen) * 2 - 1
        hess = hessian(lambda u: policy.q_value(obs, u).sum(), action)
        hessians.append(hess.reshape(3, 3))
    for hess in hessians:
        th.testing.assert_close(hess, -precision, rtol=1e-4, atol=1e-5)
    # Q(x, mu + d) - V(x) = -1/2 d^T P d
    with th.no_grad():
        out = policy.naf_net(obs)
        delta = 0.3 * (th.rand(1, 3, generator=gen) * 2 - 1)
        q_value = policy.q_value(obs, out.mu + delta)
        expected = out.value - 0.5 * delta @ precision @ delta.T
    th.testing.assert_close(q_value, expected)


def test_td_target_formula():
    rewards = th.tensor([[1.0], [2.0], [-3.0], [0.5]])
    dones = th.tensor([[0.0], [1.0], [0.0], [1.0]])
    discounts = th.tensor([[0.5], [0.5], [0.25], [0.125]])
    next_values = th.tensor([[10.0], [10.0], [-4.0], [8.0]], requires_grad=True)
    target = td_target(rewards, dones, discounts, next_values)
    # y = r + gamma_k (1 - done) V'(x'): never r + gamma * mask + V'
    expected = th.tensor([[1.0 + 0.5 * 10.0], [2.0], [-3.0 + 0.25 * -4.0], [0.5]])
    th.testing.assert_close(target, expected)
    # No gradient flows into the target network's values
    assert not target.requires_grad
    # A scalar discount works too
    th.testing.assert_close(td_target(rewards, dones, 0.5, next_values), rewards + 0.5 * (1 - dones) * next_values.detach())


def test_td_target_terminal_vs_truncated_replay_buffer():
    """SB3's buffers give dones = done * (1 - timeout): a truncation bootstraps, a termination does not."""
    obs_space = spaces.Box(-10, 10, (2,), np.float32)
    buffer = ReplayBuffer(10, obs_space, spaces.Box(-1, 1, (1,), np.float32), device="cpu", handle_timeout_termination=True)
    action = np.zeros((1, 1), dtype=np.float32)
    transitions = [
        # (reward, done, info): terminal, truncated (done=True with TimeLimit.truncated), mid-episode
        (1.0, True, {}),
        (2.0, True, {"TimeLimit.truncated": True}),
        (3.0, False, {}),
    ]
    for i, (reward, done, info) in enumerate(transitions):
        obs = np.full((1, 2), i, dtype=np.float32)
        buffer.add(obs, obs + 1, action, np.array([reward]), np.array([done]), [info])
    samples = buffer._get_samples(np.arange(3))
    gamma = 0.9
    next_values = samples.next_observations.sum(dim=1, keepdim=True) + 5.0  # any V'(x')
    target = td_target(samples.rewards, samples.dones, gamma, next_values)
    v_next = [2 * (i + 1) + 5.0 for i in range(3)]
    expected = th.tensor([[1.0], [2.0 + gamma * v_next[1]], [3.0 + gamma * v_next[2]]])
    th.testing.assert_close(target, expected)


def test_n_step_discounts():
    gamma = 0.9
    obs_space = spaces.Box(-100, 100, (1,), np.float32)
    buffer = NStepReplayBuffer(
        20,
        obs_space,
        spaces.Box(-1, 1, (1,), np.float32),
        device="cpu",
        n_steps=3,
        gamma=gamma,
        handle_timeout_termination=True,
    )
    action = np.zeros((1, 1), dtype=np.float32)
    # Episode 1: indices 0..4, terminated at 4. Episode 2: indices 5..8, truncated at 8.
    for i in range(9):
        done = i in (4, 8)
        info = {"TimeLimit.truncated": True} if i == 8 else {}
        obs = np.array([[float(i)]], dtype=np.float32)
        buffer.add(obs, obs + 1, action, np.array([float(i + 1)]), np.array([done]), [info])
    inds = np.array([0, 3, 4, 5, 7])
    samples = buffer._get_samples(inds)
    next_values = 100.0 + samples.next_observations  # V'(x') with x' = last index of the n-step window + 1
    target = td_target(samples.rewards, samples.dones, samples.discounts, next_values)

    def ret(start, k):
        return sum(gamma**j * (start + j + 1) for j in range(k))

    expected = [
        ret(0, 3) + gamma**3 * (100 + 3),  # full 3-step window, bootstrap from x_3
        ret(3, 2),  # the termination at 4 cuts the window: no bootstrap
        ret(4, 1),
        ret(5, 3) + gamma**3 * (100 + 8),
        ret(7, 2) + gamma**2 * (100 + 9),  # the truncation at 8 cuts the window but bootstraps with gamma^2
    ]
    th.testing.assert_close(samples.discounts.squeeze(1), th.tensor([gamma**3, gamma**2, gamma, gamma**3, gamma**2]))
    th.testing.assert_close(target.squeeze(1), th.tensor(expected, dtype=th.float32))


@pytest.fixture
def td_target_spy(monkeypatch):
    """Records every call of td_target made by NAF.train (arguments and result)."""
    calls = []
    original = naf_module.td_target

    def spy(rewards, dones, discounts, next_values):
        result = original(rewards, dones, discounts, next_values)
        calls.append(
            {"rewards": rewards, "dones": dones, "discounts": discounts, "next_values": next_values, "target": result}
        )
        return result

    monkeypatch.setattr(naf_module, "td_target", spy)
    return calls


def test_train_bootstraps_truncated_transitions(td_target_spy):
    # SpaceEnv never terminates, it is truncated every 20 steps: no sampled transition may be terminal
    model = make_naf(learning_starts=60, batch_size=256, gradient_steps=1)
    model.learn(100)
    assert model.replay_buffer.dones[: model.replay_buffer.pos].sum() >= 3
    assert model.replay_buffer.timeouts[: model.replay_buffer.pos].sum() >= 3
    assert len(td_target_spy) == model._n_updates > 0
    for call in td_target_spy:
        assert th.all(call["dones"] == 0)
        assert call["discounts"] == model.gamma


def test_train_does_not_bootstrap_terminal_transitions(td_target_spy):
    # BanditEnv terminates after every step: y = r
    model = NAF(
        "MlpPolicy", BanditEnv(), learning_starts=30, batch_size=16, gradient_steps=1, policy_kwargs={"net_arch": [16]}
    )
    model.learn(40)
    assert len(td_target_spy) > 0
    for call in td_target_spy:
        assert th.all(call["dones"] == 1)
        th.testing.assert_close(call["target"], call["rewards"])


def test_train_uses_n_step_discounts(td_target_spy):
    model = make_naf(n_steps=3, gamma=0.9, learning_starts=60, batch_size=64, gradient_steps=1)
    assert isinstance(model.replay_buffer, NStepReplayBuffer)
    assert model.replay_buffer.n_steps == 3 and model.replay_buffer.gamma == model.gamma
    model.learn(100)
    assert len(td_target_spy) > 0
    discounts = th.cat([call["discounts"].flatten() for call in td_target_spy])
    allowed = th.tensor([0.9, 0.9**2, 0.9**3])
    assert th.all(th.isclose(discounts.unsqueeze(1), allowed.unsqueeze(0)).any(dim=1))
    # Most windows are full (episodes are 20 steps long)
    assert th.isclose(discounts, th.tensor(0.9**3)).float().mean() > 0.5


@pytest.mark.parametrize("loss", ["mse", "huber"])
def test_train_loss_matches_reference(loss, randomize_params, monkeypatch):
    """One train() step: the loss of NAF equals an independent computation on the same minibatch."""
    model = make_naf(
        action_dim=2,
        terminate_prob=0.1,  # both terminations and truncations in the buffer
        learning_starts=200,
        batch_size=64,
        gradient_steps=1,
        loss=loss,
        huber_delta=0.5,
        mu_penalty_coef=0.3,
    )
    model.learn(150)  # fills the buffer, no training yet
    assert model._n_updates == 0
    randomize_params(model.policy.naf_net, scale=0.3, seed=7)
    with th.no_grad():  # pre-tanh mu beyond the penalty threshold for part of the batch
        model.policy.naf_net.head.bias[1:3] += th.tensor([3.5, -3.5])
    online, target = copy.deepcopy(model.policy.naf_net), copy.deepcopy(model.policy.naf_net_target)
    sampled = []
    sampler = model.replay_buffer
    original_sample = sampler.sample

    def recording_sample(*args, **kwargs):
        sampled.append(original_sample(*args, **kwargs))
        return sampled[-1]

    monkeypatch.setattr(sampler, "sample", recording_sample)
    model.train(gradient_steps=1, batch_size=64)
    assert len(sampled) == 1
    batch = sampled[0]
    assert 0 < batch.dones.sum() < 64
    with th.no_grad():
        out = online(batch.observations)
        delta = batch.actions - out.mu
        precision = out.chol @ out.chol.transpose(-1, -2)
        q_values = out.value.squeeze(1) - 0.5 * th.einsum("bi,bij,bj->b", delta, precision, delta)
        y = batch.rewards.squeeze(1) + model.gamma * (1 - batch.dones.squeeze(1)) * target.value(
            batch.next_observations
        ).squeeze(1)
        error = q_values - y
        if loss == "mse":
            q_loss = error.square().mean()
        else:
            q_loss = th.where(error.abs() < 0.5, 0.5 * error.square(), 0.5 * (error.abs() - 0.5 * 0.5)).mean()
        penalty = th.clamp(out.mu_preact.abs() - 3.0, min=0).square().sum(dim=1).mean()
    assert penalty > 0
    logged = model.logger.name_to_value
    assert np.isclose(logged["train/loss"], (q_loss + 0.3 * penalty).item(), rtol=1e-4)
    assert np.isclose(logged["naf/q_loss"], q_loss.item(), rtol=1e-4)
    assert np.isclose(logged["naf/mu_penalty"], penalty.item(), rtol=1e-4)
    assert logged["train/n_updates"] == 1


def test_no_gradient_reaches_target_network():
    tau = 0.1
    model = make_naf(learning_starts=200, batch_size=32, gradient_steps=1, tau=tau)
    model.learn(100)  # fills the buffer without training
    online, target = model.policy.naf_net, model.policy.naf_net_target
    assert all(not p.requires_grad for p in target.parameters())
    old_online = [p.detach().clone() for p in online.parameters()]
    old_target = [p.detach().clone() for p in target.parameters()]
    model.train(gradient_steps=1, batch_size=32)
    assert all(p.grad is None for p in target.parameters())
    assert any(p.grad is not None for p in online.parameters())
    assert any(not th.equal(p, old) for p, old in zip(online.parameters(), old_online, strict=True))
    # The target moved only by the Polyak average with the updated online network
    for p_target, p_old_target, p_online in zip(target.parameters(), old_target, online.parameters(), strict=True):
        th.testing.assert_close(p_target, (1 - tau) * p_old_target + tau * p_online, rtol=1e-5, atol=1e-6)
    assert any(not th.equal(p, old) for p, old in zip(target.parameters(), old_target, strict=True))


def test_mu_saturation_penalty():
    threshold = 3.0
    inside = th.tensor([[0.0, 2.9], [-3.0, 3.0], [1.0, -2.5]])
    assert mu_saturation_penalty(inside, threshold) == 0
    outside = th.tensor([[4.0, 0.0], [-5.0, 3.5], [0.0, 0.0]], requires_grad=True)
    penalty = mu_saturation_penalty(outside, threshold)
    expected = (1.0**2 + (2.0**2 + 0.5**2) + 0.0) / 3
    assert penalty > 0
    assert np.isclose(penalty.item(), expected)
    penalty.backward()
    # The gradient pulls |z| back towards the threshold and leaves the inside alone
    grad = outside.grad
    assert grad[0, 0] > 0 and grad[1, 0] < 0 and grad[1, 1] > 0
    assert grad[0, 1] == 0 and th.all(grad[2] == 0)
