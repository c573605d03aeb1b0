"""
MPC (receding-horizon iLQG on the true MuJoCo model, appendix 1.5): control rate with one and two threads against a
naive baseline in the same run, and episode returns against random actions (and the scripted controllers of the
sb3_naf/ domains), plus a picture of MPC's fingertip path next to NAF's on Reacher-v5.

    python benchmarks/mpc.py                                         # all envs (about 15 min on 2 cores)
    python benchmarks/mpc.py --envs Reacher-v5 --episodes 2 --rate-steps 10 --naf-timesteps 2000 --out /tmp/mpc

Naive baseline: the same MPC whose model steps a private env copy row by row (``mj_setState`` + ``mj_step`` per
finite-difference column and per line-search candidate) instead of one batched ``mujoco.rollout`` call.
Writes ``mpc.{md,csv,json,png}``.
"""

import argparse
import csv
import json
import os
import sys
import time
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import RESULTS_DIR, markdown_table, meta_markdown, metadata, write_json

import sb3_naf  # noqa: F401  (registers the sb3_naf/ envs)
from sb3_naf.control import MPCController
from sb3_naf.dynamics import MujocoModel
from sb3_naf.dynamics.mujoco_model import STATE_SPEC

DEFAULT_ENVS = [
    "Reacher-v5",
    "HalfCheetah-v5",
    "sb3_naf/CartpoleSwingup-v0",
    "sb3_naf/Reacher3-v0",
    "sb3_naf/Peg-v0",
    "sb3_naf/Canada2d-v0",
    "sb3_naf/Gripper-v0",
    "sb3_naf/Swimmer6-v0",
]


class NaiveMujocoModel(MujocoModel):
    """The baseline: every transition by ``mj_setState`` + ``frame_skip`` ``mj_step`` calls on one MjData, in Python."""

    def _simulate(self, states: np.ndarray, controls: np.ndarray) -> np.ndarray:
        data = self._datas[0]
        out = np.empty((len(states), controls.shape[1], self.state_dim))
        for i in range(len(states)):
            mujoco.mj_setState(self.model, data, states[i], STATE_SPEC)
            for j in range(controls.shape[1]):
                data.ctrl[:] = controls[i, j]
                mujoco.mj_step(self.model, data)
                mujoco.mj_getState(self.model, data, out[i, j], STATE_SPEC)
        return out


def make_mpc(env: gym.Env, args: argparse.Namespace, nthread: int = 1, naive: bool = False) -> MPCController:
    cls = NaiveMujocoModel if naive else MujocoModel
    model = cls(env, nthread=nthread, fd_method="forward")
    alphas = 10 ** np.linspace(0, -3, args.alphas)
    return MPCController(model, env, horizon=args.horizon, iterations=args.iterations, ilqg_kwargs={"alphas": alphas})


def control_rate(env_id: str, args: argparse.Namespace, nthread: int, naive: bool) -> float:
    """MPC control steps per second from seed 0 (the env step included), after one warm-up step."""
    env = gym.make(env_id)
    mpc = make_mpc(env, args, nthread, naive)
    obs, _ = env.reset(seed=0)
    obs, *_ = env.step(mpc.predict(obs)[0])
    start = time.perf_counter()
    for _ in range(args.rate_steps):
        obs, _, terminated, truncated, _ = env.step(mpc.predict(obs)[0])
        if terminated or truncated:
            obs, _ = env.reset()
            mpc.reset()
    rate = args.rate_steps / (time.perf_counter() - start)
    mpc.model.close()  # type: ignore[attr-defined]
    env.close()
    return rate


def episodes(env_id: str, policy: str, args: argparse.Namespace, naf: Any = None) -> dict[str, Any]:
    """Returns over ``args.episodes`` episodes (seeds 0..), each cut at ``args.max_steps``; Reacher fingertip paths."""
    env = gym.make(env_id)
    controller: Any = None
    if policy == "mpc":
        controller = make_mpc(env, args, nthread=1)
    elif policy == "scripted":
        controller = env.unwrapped.make_scripted_controller()  # type: ignore[attr-defined]
    env.action_space.seed(0)
    returns, final_distances, paths = [], [], []
    for episode in range(args.episodes):
        obs, _ = env.reset(seed=episode)
        if controller is not None:
            controller.reset()
        total, done, steps, path = 0.0, False, 0, []
        while not done and steps < args.max_steps:
            if policy == "random":
                action = env.action_space.sample()
            elif policy == "naf":
                action, _ = naf.predict(obs, deterministic=True)
            elif policy == "mpc":
                action, _ = controller.predict(obs)
            else:
                action = controller(obs)
            obs, reward, terminated, truncated, _ = env.step(action)
            total += float(reward)
            steps += 1
            done = terminated or truncated
            if env_id == "Reacher-v5":
                path.append(env.unwrapped.get_body_com("fingertip")[:2].copy())  # type: ignore[attr-defined]
        returns.append(total)
        if env_id == "Reacher-v5":
            final_distances.append(float(np.linalg.norm(obs[-3:])))
            paths.append({"path": np.array(path).tolist(), "target": env.unwrapped.get_body_com("target")[:2].tolist()})  # type: ignore[attr-defined]
    env.close()
    result: dict[str, Any] = {"returns": returns, "mean": float(np.mean(returns)), "std": float(np.std(returns))}
    if final_distances:
        result["final_distance_mean"] = float(np.mean(final_distances))
        result["final_distance_max"] = float(np.max(final_distances))
        result["paths"] = paths
    return result


def train_naf(timesteps: int) -> Any:
    """NAF with the Reacher-v5 settings of zoo_configs/naf.yml (the learning benchmark's), seed 0."""
    import torch as th
    from learning import build_experiment

    th.set_num_threads(1)
    experiment = build_experiment("naf", "Reacher-v5", seed=0)
    model = experiment.model
    model.learn(timesteps, callback=experiment.callbacks)
    return model


def plot(results: dict[str, Any], out: str) -> None:
    import matplotlib.pyplot as plt

    n_paths = min(3, len(results.get("mpc", {}).get("paths", [])))
    fig, axes = plt.subplots(1, max(n_paths, 1), figsize=(4.3 * max(n_paths, 1), 4), squeeze=False)
    for seed, ax in enumerate(axes[0][:n_paths]):
        target = None
        for policy, style in [("mpc", "-"), ("naf", "--")]:
            paths = results.get(policy, {}).get("paths", [])
            if seed < len(paths):
                path = np.array(paths[seed]["path"])
                ax.plot(path[:, 0], path[:, 1], style, label=f"{policy.upper()} fingertip", marker=".", markersize=3)
                target = paths[seed]["target"]
        if target is not None:
            ax.plot(*target, "r*", markersize=14, label="target")
        ax.add_patch(plt.Circle((0, 0), 0.21, fill=False, color="0.7"))
        ax.set_xlim(-0.23, 0.23)
        ax.set_ylim(-0.23, 0.23)
        ax.set_aspect("equal")
        ax.set_title(f"Reacher-v5, seed {seed}")
        ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=DEFAULT_ENVS)
    parser.add_argument("--horizon", type=int, default=20)
    parser.add_argument("--iterations", type=int, default=1)
    parser.add_argument("--alphas", type=int, default=5, help="line-search step sizes, 10^linspace(0, -3, n)")
    parser.add_argument("--episodes", type=int, default=3, help="episodes per policy (Reacher-v5: --reacher-episodes)")
    parser.add_argument("--reacher-episodes", type=int, default=10)
    parser.add_argument("--max-steps", type=int, default=200, help="episodes are cut at this many steps")
    parser.add_argument("--rate-steps", type=int, default=40, help="control steps timed per rate measurement")
    parser.add_argument("--naf-model", default=None, help="a saved NAF model for Reacher-v5 (default: train one)")
    parser.add_argument("--naf-timesteps", type=int, default=30_000)
    parser.add_argument("--out", default=RESULTS_DIR)
    args = parser.parse_args()
    import torch as th

    th.set_num_threads(1)

    rows, results = [], {}
    for env_id in args.envs:
        entry: dict[str, Any] = {"env": env_id}
        for name, nthread, naive in [("naive_1", 1, True), ("batched_1", 1, False), ("batched_2", 2, False)]:
            entry[f"rate_{name}"] = control_rate(env_id, args, nthread, naive)
        print(env_id, {k: round(v, 1) for k, v in entry.items() if k.startswith("rate")})
        saved_episodes = args.episodes
        if env_id == "Reacher-v5":
            args.episodes = args.reacher_episodes
        policies = ["random", "mpc"] + (["scripted"] if env_id.startswith("sb3_naf/") else [])
        per_policy = {}
        for policy in policies:
            per_policy[policy] = episodes(env_id, policy, args)
            print(f"  {policy}: {per_policy[policy]['mean']:.2f} ± {per_policy[policy]['std']:.2f}")
        if env_id == "Reacher-v5":
            if args.naf_model:
                from sb3_naf import NAF

                naf = NAF.load(args.naf_model)
            else:
                naf = train_naf(args.naf_timesteps)
            per_policy["naf"] = episodes(env_id, "naf", args, naf=naf)
            print(f"  naf: {per_policy['naf']['mean']:.2f} ± {per_policy['naf']['std']:.2f}")
        entry["episodes"] = args.episodes
        args.episodes = saved_episodes
        results[env_id] = per_policy
        for policy, res in per_policy.items():
            entry[f"{policy}_mean"], entry[f"{policy}_std"] = res["mean"], res["std"]
            if "final_distance_mean" in res:
                entry[f"{policy}_final_distance_mean"] = res["final_distance_mean"]
                entry[f"{policy}_final_distance_max"] = res["final_distance_max"]
        rows.append(entry)

    meta = metadata("cpu")
    td3 = None
    learning = os.path.join(RESULTS_DIR, "learning.json")
    if os.path.exists(learning):
        with open(learning) as file:
            summary = json.load(file)["summary"]
        td3 = next((s for s in summary if s["env"] == "Reacher-v5" and s["algo"] == "td3"), None)
    write_json(
        os.path.join(args.out, "mpc.json"),
        {"meta": meta, "settings": vars(args), "rows": rows, "results": results, "td3_reacher": td3},
    )
    fields = sorted({key for row in rows for key in row}, key=lambda k: (k != "env", k))
    with open(os.path.join(args.out, "mpc.csv"), "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)

    def cell(row: dict[str, Any], policy: str) -> str:
        return f"{row[policy + '_mean']:.2f} ± {row[policy + '_std']:.2f}" if policy + "_mean" in row else ""

    table = [
        [
            r["env"],
            f"{r['rate_naive_1']:.1f}",
            f"{r['rate_batched_1']:.1f} ({r['rate_batched_1'] / r['rate_naive_1']:.1f}x)",
            f"{r['rate_batched_2']:.1f} ({r['rate_batched_2'] / r['rate_naive_1']:.1f}x)",
            r["episodes"],
            cell(r, "random"),
            cell(r, "mpc"),
            cell(r, "scripted"),
            cell(r, "naf"),
        ]
        for r in rows
    ]
    header = ["env", "naive steps/s", "MPC steps/s, 1 thread", "MPC steps/s, 2 threads", "episodes", "random", "MPC"]
    header += ["scripted", f"NAF ({args.naf_timesteps} steps)"]
    reacher = next((r for r in rows if r["env"] == "Reacher-v5"), None)
    lines = [
        "# MPC: receding-horizon iLQG on the true MuJoCo model",
        "",
        meta_markdown(meta),
        "",
        f"H = {args.horizon}, {args.iterations} iLQG iteration(s) per control step, {args.alphas} line-search steps, "
        "forward-difference Jacobians through batched `mujoco.rollout`, Gauss-Newton reward expansion. Control rate: "
        f"{args.rate_steps} steps from seed 0 (env step included); naive = the same MPC stepping a private MjData row by "
        f"row in Python. Returns: episodes from seeds 0.., cut at {args.max_steps} steps, mean ± std.",
        "",
        markdown_table(header, table),
        "",
    ]
    if reacher is not None:
        lines.append(
            f"Reacher-v5: MPC's final fingertip-target distance {reacher['mpc_final_distance_mean'] * 100:.2f} cm on average "
            f"(max {reacher['mpc_final_distance_max'] * 100:.2f} cm) over {reacher['episodes']} episodes"
            + (f"; TD3 after 30k steps in `learning.md`: {td3['final_mean']:.2f} ± {td3['final_std']:.2f}." if td3 else ".")
        )
        lines.append("")
        lines.append("![MPC vs NAF fingertip paths](mpc.png)")
    markdown = "\n".join(lines) + "\n"
    with open(os.path.join(args.out, "mpc.md"), "w") as file:
        file.write(markdown)
    print(markdown)
    if "Reacher-v5" in results:
        plot(results["Reacher-v5"], os.path.join(args.out, "mpc.png"))


if __name__ == "__main__":
    main()
