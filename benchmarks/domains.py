"""
The paper's task domains (appendix Table 1): sizes, horizons, and the returns of random actions and of each env's
scripted controller (``env.unwrapped.make_scripted_controller()``), the same episodes seeds for both, plus a PNG
render of each env (``MUJOCO_GL=egl``).

    MUJOCO_GL=egl python benchmarks/domains.py                      # all sb3_naf/ envs, 10 episodes each
    MUJOCO_GL=egl python benchmarks/domains.py --envs sb3_naf/Peg-v0 --episodes 3 --out /tmp/domains

Writes ``domains.{md,csv,json}`` and ``domains/<Name>.png`` (plus ``domains.png``, all renders side by side).
"""

import argparse
import csv
import os
import sys
import time
from typing import Any

import gymnasium as gym
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import RESULTS_DIR, markdown_table, meta_markdown, metadata, write_json

from sb3_naf.envs import ENV_SPECS, PAPER_DOMAINS


def run_episodes(env: gym.Env, policy: str, episodes: int, seed: int) -> dict[str, Any]:
    """
    :param policy: "random" (uniform actions, action-space seeded) or "scripted"
    :return: per-episode returns, final success flags and final info of each episode
    """
    controller = env.unwrapped.make_scripted_controller() if policy == "scripted" else None  # type: ignore[attr-defined]
    env.action_space.seed(seed)
    returns, successes = [], []
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed + episode)
        if controller is not None:
            controller.reset()
        total, done, info = 0.0, False, {}
        while not done:
            action = env.action_space.sample() if controller is None else controller(obs)
            obs, reward, terminated, truncated, info = env.step(action)
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
        successes.append(bool(info.get("is_success", False)))
    has_success = "is_success" in info
    return {"returns": returns, "success_rate": float(np.mean(successes)) if has_success else None}


def render_png(env_id: str, path: str, steps: int) -> bool:
    """Render the env after ``steps`` scripted steps from seed 0; False when no OpenGL backend is available."""
    try:
        import matplotlib.pyplot as plt

        env = gym.make(env_id, render_mode="rgb_array", width=480, height=480)
        obs, _ = env.reset(seed=0)
        controller = env.unwrapped.make_scripted_controller()  # type: ignore[attr-defined]
        controller.reset()
        for _ in range(steps):
            obs, *_ = env.step(controller(obs))
        frame = env.render()
        env.close()
    except Exception as error:  # no GL backend: report it, keep the numbers
        print(f"{env_id}: no render ({error!r}); set MUJOCO_GL=egl")
        return False
    os.makedirs(os.path.dirname(path), exist_ok=True)
    plt.imsave(path, frame)
    return True


def montage(paths: dict[str, str], out: str) -> None:
    import matplotlib.pyplot as plt

    cols = 4
    rows = int(np.ceil(len(paths) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3 * cols, 3 * rows))
    for ax in np.ravel(axes):
        ax.axis("off")
    for ax, (name, path) in zip(np.ravel(axes), paths.items(), strict=False):
        ax.imshow(plt.imread(path))
        ax.set_title(name, fontsize=9)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=list(ENV_SPECS))
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0, help="episodes use seeds seed, seed+1, ...")
    parser.add_argument("--render-steps", type=int, default=30, help="scripted steps before the PNG render")
    parser.add_argument("--out", default=RESULTS_DIR)
    args = parser.parse_args()
    import torch as th

    th.set_num_threads(1)  # nothing here uses torch; the metadata reports the benchmarks' common setting
    paper_name = {env_id: name for name, env_id in PAPER_DOMAINS.items()}
    results, pictures = [], {}
    for env_id in args.envs:
        env = gym.make(env_id)
        base = env.unwrapped
        entry: dict[str, Any] = {
            "paper_domain": paper_name.get(env_id, ""),
            "env": env_id,
            "obs_dim": int(env.observation_space.shape[0]),
            "action_dim": int(env.action_space.shape[0]),
            "horizon": env.spec.max_episode_steps if env.spec else None,
            "dt": float(base.dt),  # type: ignore[attr-defined]
        }
        for policy in ["random", "scripted"]:
            start = time.perf_counter()
            run = run_episodes(env, policy, args.episodes, args.seed)
            returns = np.array(run["returns"])
            entry[f"{policy}_returns"] = run["returns"]
            entry[f"{policy}_mean"] = float(returns.mean())
            entry[f"{policy}_std"] = float(returns.std())
            entry[f"{policy}_success_rate"] = run["success_rate"]
            entry[f"{policy}_steps_per_second"] = args.episodes * (entry["horizon"] or 0) / (time.perf_counter() - start)
        env.close()
        name = env_id.split("/")[-1].rsplit("-", 1)[0]
        png = os.path.join(args.out, "domains", f"{name}.png")
        if render_png(env_id, png, args.render_steps):
            pictures[name] = png
            entry["picture"] = os.path.relpath(png, args.out)
        results.append(entry)
        print(
            f"{env_id}: random {entry['random_mean']:.2f} ± {entry['random_std']:.2f}, "
            f"scripted {entry['scripted_mean']:.2f} ± {entry['scripted_std']:.2f}"
        )

    meta = metadata("cpu")
    write_json(os.path.join(args.out, "domains.json"), {"meta": meta, "settings": vars(args), "results": results})
    fields = [key for key in results[0] if not key.endswith("_returns")]
    with open(os.path.join(args.out, "domains.csv"), "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=fields, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(results)

    def success(value: float | None) -> str:
        return "" if value is None else f"{100 * value:.0f}%"

    rows = [
        [
            r["paper_domain"],
            f"`{r['env']}`",
            r["obs_dim"],
            r["action_dim"],
            f"{r['horizon']} x {r['dt']:g} s",
            f"{r['random_mean']:.2f} ± {r['random_std']:.2f}",
            f"{r['scripted_mean']:.2f} ± {r['scripted_std']:.2f}",
            f"{success(r['random_success_rate'])} / {success(r['scripted_success_rate'])}",
            f"![]({r['picture']})" if "picture" in r else "",
        ]
        for r in results
    ]
    header = ["paper", "env id", "obs", "act", "horizon", "random return", "scripted return", "success rnd/scr", "picture"]
    markdown = "\n".join(
        [
            "# The paper's task domains: random vs scripted controller",
            "",
            meta_markdown(meta),
            "",
            f"{args.episodes} episodes per policy, env seeds {args.seed}..{args.seed + args.episodes - 1} for both "
            "policies; return = undiscounted sum over the horizon, mean ± std over episodes; success = `is_success` at "
            "the last step. Picture: seed 0 after "
            f"{args.render_steps} scripted steps. The paper's Cheetah and Walker2d are Gymnasium's `HalfCheetah-v5` and "
            "`Walker2d-v5` (not listed: no scripted controller).",
            "",
            markdown_table(header, rows),
            "",
        ]
    )
    with open(os.path.join(args.out, "domains.md"), "w") as file:
        file.write(markdown)
    print(markdown)
    if pictures:
        montage(pictures, os.path.join(args.out, "domains.png"))


if __name__ == "__main__":
    main()
