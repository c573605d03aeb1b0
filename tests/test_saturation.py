"""
The mu-saturation remedy: a tanh-bounded mean stuck at a bound gets no gradient (1 - tanh(z)^2 ~ 0); the
penalty on the pre-tanh activation pulls it back where the Q-loss can move it to the optimum again.

Bandit task: reward -(a - 0.3)^2, one step per episode, so the optimal action is 0.3 in every state.
mu's output bias starts at +10 (mu = tanh(10) = 1 - 4e-9). The bias is +10 rather than, say, +8 because
Adam normalises gradients: at z = 8 the Q-loss gradient (~1e-7) is still above Adam's eps (1e-8) and mu
escapes slowly even without the penalty; at z = 10 (1 - tanh^2 = 8e-9) it does not.
"""

import numpy as np
import pytest
import torch as th
from envs import BanditEnv

from sb3_naf import NAF

TARGET = 0.3
LR = 3e-3
N_UPDATES = 1200


def saturated_model(mu_penalty_coef: float, seed: int) -> NAF:
    kwargs = {} if mu_penalty_coef is None else {"mu_penalty_coef": mu_penalty_coef}
    model = NAF(
        "MlpPolicy",
        BanditEnv(target=TARGET),
        learning_rate=LR,
        learning_starts=256,
        batch_size=64,
        gradient_steps=1,
        gamma=0.0,
        policy_kwargs={"net_arch": [32, 32]},
        seed=seed,
        **kwargs,
    )
    with th.no_grad():
        model.policy.naf_net.head.bias[1] = 10.0  # row 1 of the shared head is mu's pre-activation
    model.learn(256)  # uniform random actions fill the buffer; no update yet
    assert model._n_updates == 0
    return model


def greedy_actions(model: NAF) -> np.ndarray:
    obs = np.random.default_rng(0).uniform(-1, 1, (128, 2)).astype(np.float32)
    actions, _ = model.predict(obs, deterministic=True)
    return actions


def mu_preactivations(model: NAF) -> np.ndarray:
    obs = th.as_tensor(np.random.default_rng(0).uniform(-1, 1, (128, 2)).astype(np.float32))
    with th.no_grad():
        return model.policy.naf_net(obs).mu_preact.numpy()


@pytest.mark.parametrize("seed", [0, 1])
def test_penalty_unsticks_saturated_mu(seed):
    model = saturated_model(mu_penalty_coef=None, seed=seed)  # the default coefficient
    assert model.mu_penalty_coef > 0
    assert np.all(greedy_actions(model) > 0.999)
    model.train(gradient_steps=N_UPDATES, batch_size=64)
    # Back inside the penalty threshold, where tanh passes gradient ...
    assert np.all(np.abs(mu_preactivations(model)) < model.mu_penalty_threshold)
    # ... and from there the Q-loss brought mu to the optimum
    actions = greedy_actions(model)
    assert np.all(actions < 0.7)
    assert abs(actions.mean() - TARGET) < 0.1
    assert model.logger.name_to_value["naf/mu_saturation"] == 0


@pytest.mark.parametrize("seed", [0, 1])
def test_without_penalty_mu_stays_saturated(seed):
    model = saturated_model(mu_penalty_coef=0.0, seed=seed)
    model.train(gradient_steps=N_UPDATES, batch_size=64)
    assert np.all(mu_preactivations(model) > 9)
    assert np.all(np.abs(greedy_actions(model)) > 0.99)
    # The diagnostic reports it
    assert model.logger.name_to_value["naf/mu_saturation"] > 0.99
