"""
``make demo``: train NAF on Reacher-v5 with a progress bar, evaluate it, save it under ``runs/``.

Run ``python -m sb3_naf.demo --help`` for the options. The default budget finishes in a few minutes on a
2-core CPU machine.
"""

import argparse
import json
import os
import platform
import time

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.noise import NormalActionNoise

import sb3_naf
from sb3_naf import NAF


def main(argv: list[str] | None = None) -> float:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="Reacher-v5", help="Gymnasium env id")
    parser.add_argument(
        "--timesteps",
        type=int,
        default=None,
        help="env steps of training (default: NAF.default_total_timesteps(), the env's n_timesteps in "
        "zoo_configs/naf.yml, 30k for Reacher-v5, else 100k)",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--noise-std", type=float, default=0.1, help="Gaussian exploration noise (scaled action space)")
    parser.add_argument("--gradient-steps", type=int, default=1, help="gradient updates per env step")
    parser.add_argument("--eval-episodes", type=int, default=20)
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--out", default="runs", help="output folder")
    parser.add_argument("--no-progress-bar", action="store_true")
    args = parser.parse_args(argv)

    th.set_num_threads(args.threads)
    env = gym.make(args.env)
    n_actions = env.action_space.shape[0]  # type: ignore[index]
    model = NAF(
        "MlpPolicy",
        env,
        gradient_steps=args.gradient_steps,
        action_noise=NormalActionNoise(np.zeros(n_actions), args.noise_std * np.ones(n_actions)),
        seed=args.seed,
        verbose=0,
    )
    if args.timesteps is None:
        args.timesteps = model.default_total_timesteps()
    print(f"sb3_naf {sb3_naf.__version__}: training NAF on {args.env} for {args.timesteps} steps (seed {args.seed})")
    start = time.time()
    model.learn(total_timesteps=args.timesteps, progress_bar=not args.no_progress_bar)
    train_time = time.time() - start

    eval_env = Monitor(gym.make(args.env))
    eval_env.reset(seed=args.seed + 10_000)
    episode_returns, _ = evaluate_policy(
        model, eval_env, n_eval_episodes=args.eval_episodes, deterministic=True, return_episode_rewards=True
    )
    mean_return, std_return = float(np.mean(episode_returns)), float(np.std(episode_returns))

    run_dir = os.path.join(args.out, f"naf_{args.env}_seed{args.seed}")
    os.makedirs(run_dir, exist_ok=True)
    model.save(os.path.join(run_dir, "model"))
    result = {
        "env": args.env,
        "timesteps": args.timesteps,
        "seed": args.seed,
        "gradient_steps": args.gradient_steps,
        "noise_std": args.noise_std,
        "eval_episodes": args.eval_episodes,
        "mean_return": float(mean_return),
        "std_return": float(std_return),
        "train_seconds": round(train_time, 1),
        "env_steps_per_second": round(args.timesteps / train_time, 1),
        "versions": {"sb3_naf": sb3_naf.__version__, "torch": th.__version__, "python": platform.python_version()},
    }
    with open(os.path.join(run_dir, "result.json"), "w") as file:
        json.dump(result, file, indent=2)
    print(
        f"mean evaluation return over {args.eval_episodes} episodes: {mean_return:.3f} +/- {std_return:.3f} "
        f"({train_time:.0f} s of training, {result['env_steps_per_second']} steps/s)"
    )
    print(f"model saved to {run_dir}/model.zip, result in {run_dir}/result.json")
    return float(mean_return)


if __name__ == "__main__":
    main()
