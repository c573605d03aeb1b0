"""benchmarks/acceleration.py's re-evaluation of a run's best and final policies (issue 19's collapse rule)."""

import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import acceleration

from sb3_naf import NAF


class _Experiment:
    """The part of an rl-zoo3 experiment that :func:`acceleration.reevaluate` uses: a seeded eval env."""

    def make_eval_env(self, seed: int | None = None) -> Any:
        return make_vec_env("Pendulum-v1", n_envs=1, seed=seed)


def _returns(model: NAF, seed: int, n_episodes: int) -> np.ndarray:
    env = _Experiment().make_eval_env(seed)
    env.reset()
    returns, _ = evaluate_policy(model, env, n_eval_episodes=n_episodes, deterministic=True, return_episode_rewards=True)
    return np.asarray(returns)


def test_reevaluate_scores_the_best_snapshot_and_the_final_policy_on_the_same_starts() -> None:
    th.set_num_threads(1)
    model = NAF("MlpPolicy", "Pendulum-v1", policy_kwargs={"net_arch": [16]}, seed=3)
    best = {"samples": 100, "eval_mean": -1.0, "snapshot": acceleration.policy_snapshot(model)}
    best_returns = _returns(model, 7 + 30_000, 3)
    with th.no_grad():  # the "final" policy: every parameter moved
        for parameter in model.policy.parameters():
            parameter.add_(0.5 * th.randn_like(parameter))
    final_parameters = [p.detach().clone() for p in model.policy.parameters()]
    final_returns = _returns(model, 7 + 30_000, 3)
    assert not np.allclose(best_returns, final_returns)

    result = acceleration.reevaluate(_Experiment(), model, best, seed=7, n_episodes=3)

    assert result["best_samples"] == 100 and result["episodes"] == 3
    assert math.isclose(result["best_mean"], best_returns.mean(), rel_tol=1e-9)
    assert math.isclose(result["final_mean"], final_returns.mean(), rel_tol=1e-9)
    assert math.isclose(result["drop_mean"], (best_returns - final_returns).mean(), rel_tol=1e-9)
    assert math.isclose(result["final_se"], final_returns.std(ddof=1) / math.sqrt(3), rel_tol=1e-9)
    # the model keeps its final policy
    assert all(th.equal(p, q) for p, q in zip(model.policy.parameters(), final_parameters, strict=True))


def test_collapse_columns_come_from_the_last_row_of_every_run() -> None:
    def run(best: float, final: float) -> list[dict]:
        rows = [{"eval_mean": -5.0, "reeval_best_mean": math.nan, "reeval_final_mean": math.nan}]
        return [*rows, {"eval_mean": -4.0, "reeval_best_mean": best, "reeval_final_mean": final}]

    found = acceleration.reevaluations([run(-3.0, -3.5), run(-2.0, -2.0)])
    assert found == [{"best_mean": -3.0, "final_mean": -3.5}, {"best_mean": -2.0, "final_mean": -2.0}]
    assert acceleration.reevaluations([run(-3.0, -3.5), [{"eval_mean": -4.0}]]) is None  # one run without it
    assert acceleration.reevaluations([[{"eval_mean": -4.0}]]) is None
