"""
Where the NN ensemble's one-step error sits on Reacher-v5, per observation dimension: MBPO's ensemble
(:class:`sb3_naf.dynamics.EnsembleModel` defaults: 7 members, 5 elites, 4 x 200) fitted on random-action
transitions, its prediction error on held-out transitions against the size of the change itself (1.0: no better than
"no change"), for the elites' mean and for a random elite's sample (what imagination draws by default), on
random-action steps and on slow ones (actions scaled by 0.2, as a policy near its target moves).

``--constant-outputs-in-loss`` fits with every output in the loss, the ones that never change in the data (Reacher-v5's
target position) included, for comparison with the package's fit, which leaves those out
(``benchmarks/results/ensemble_constant_outputs.md``).

Writes ``results/<tag>.{md,json}``.

    python benchmarks/ensemble_fit.py --samples 5000
"""

import argparse
import os
import sys
import time
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import RESULTS_DIR, markdown_table, meta_markdown, metadata, write_json


def collect(env_id: str, n: int, action_scale: float, seed: int) -> tuple[np.ndarray, ...]:
    """``n`` transitions of uniform random actions times ``action_scale``: (obs, actions, next_obs, rewards)."""
    import gymnasium as gym

    env = gym.make(env_id)
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    rows: list[tuple[Any, ...]] = []
    for _ in range(n):
        action = (action_scale * rng.uniform(env.action_space.low, env.action_space.high)).astype(np.float32)
        next_obs, reward, terminated, truncated, _ = env.step(action)
        rows.append((obs, action, next_obs, reward))
        obs = next_obs
        if terminated or truncated:
            obs, _ = env.reset()
    return tuple(np.array([row[k] for row in rows], dtype=np.float64) for k in range(4))


def fit_and_measure(args: argparse.Namespace, constant_in_loss: bool) -> dict[str, Any]:
    import gymnasium as gym
    import torch as th

    import sb3_naf.dynamics.ensemble as ensemble_module
    from sb3_naf.dynamics import EnsembleModel

    th.set_num_threads(1)
    original = ensemble_module.gaussian_nll
    if constant_in_loss:  # every output in the loss, the constant ones included
        ensemble_module.gaussian_nll = lambda mean, logvar, target, learned=None: original(mean, logvar, target)
    try:
        train = collect(args.env, args.samples, 1.0, args.seed)
        model = EnsembleModel.from_env(gym.make(args.env), reward_fn="known", seed=args.seed)
        start = time.perf_counter()
        stats = model.fit(*train)
        fit_s = time.perf_counter() - start
    finally:
        ensemble_module.gaussian_nll = original
    rows = []
    for name, scale, seed in (("random actions", 1.0, args.seed + 1), ("slow (0.2 x random)", 0.2, args.seed + 2)):
        obs, actions, next_obs, rewards = collect(args.env, args.test_samples, scale, seed)
        change = np.sqrt(np.mean((next_obs - obs) ** 2, axis=0))
        for kind, deterministic in (("elite mean", True), ("sample", False)):
            predicted, predicted_rewards = model.predict(obs, actions, deterministic=deterministic)
            error = np.sqrt(np.mean((predicted - next_obs) ** 2, axis=0))
            varying = change > 0
            relative = np.full(len(change), np.nan)
            relative[varying] = error[varying] / change[varying]
            rows.append(
                {
                    "test": name,
                    "prediction": kind,
                    "error_over_change": relative.tolist(),
                    "reward_mae": float(np.mean(np.abs(predicted_rewards - rewards))),
                }
            )
    return {"constant_outputs_in_loss": constant_in_loss, "epochs": int(stats["epochs"]), "fit_s": fit_s, "rows": rows}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="Reacher-v5")
    parser.add_argument("--samples", type=int, default=5000)
    parser.add_argument("--test-samples", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--tag", default="ensemble_constant_outputs")
    parser.add_argument("--out", default=RESULTS_DIR)
    args = parser.parse_args()
    results = [fit_and_measure(args, constant_in_loss) for constant_in_loss in (True, False)]
    meta = metadata()
    write_json(os.path.join(args.out, f"{args.tag}.json"), {"meta": meta, "settings": vars(args), "results": results})
    obs_dim = len(results[0]["rows"][0]["error_over_change"])
    header = ["loss", "epochs", "fit s", "test", "prediction", *[f"dim {k}" for k in range(obs_dim)], "reward MAE"]
    cells = []
    for result in results:
        for row in result["rows"]:
            cells.append(
                [
                    "constant outputs in" if result["constant_outputs_in_loss"] else "constant outputs left out",
                    result["epochs"],
                    f"{result['fit_s']:.0f}",
                    row["test"],
                    row["prediction"],
                    *["n/a" if np.isnan(v) else f"{v:.2f}" for v in row["error_over_change"]],
                    f"{row['reward_mae']:.4f}",
                ]
            )
    table = markdown_table(header, cells)
    with open(os.path.join(args.out, f"{args.tag}.md"), "w") as file:
        file.write(f"# One-step error of the NN ensemble on {args.env}, per observation dimension\n\n")
        file.write(f"{meta_markdown(meta)}\n\n")
        file.write(
            f"MBPO's ensemble (7 members, 5 elites, 4 x 200, the env's known reward) fitted on {args.samples} random-action "
            f"transitions; error on {args.test_samples} held-out ones, per dimension as RMS error / RMS change of that "
            "dimension (1.0: no better than predicting no change; 'n/a': a dimension that never changes, Reacher-v5's "
            "target position, dims 4-5). Dims 0-3: cos / sin of the joint angles, 6-7: joint velocities, 8-9: "
            "fingertip - target.\n\n"
        )
        file.write(table + "\n")
    print(table)


if __name__ == "__main__":
    main()
