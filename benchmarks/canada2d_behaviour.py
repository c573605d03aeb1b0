"""
What plain NAF does on ``sb3_naf/Canada2d-v0`` while it trains, against what the scripted strike, MPC and noise around
a still arm do (issue 20: "check what MPC and the scripted strike do that NAF does not, and look at the exploration").

NAF is trained with its zoo entry (``zoo_configs/naf.yml``, or ``--algo`` for a ``benchmarks/configs`` file) for
``--timesteps`` steps. Every episode of its training env (the noisy behaviour policy: what reaches the replay buffer)
and every greedy evaluation (``--eval-episodes`` episodes from env seeds 1000, 1001, ... every ``--eval-every`` steps)
is summarised from its observations (blade, puck and target positions are in the observation):

- ``touched``: the puck moved more than 2 mm from its start;
- ``struck``: the puck ended at least 5 cm closer to the target than it started (a useful strike);
- ``ever on target``: the puck was within the success radius at some step;
- ``blade dist``: mean over the episode's steps of the blade-to-puck distance (m);
- ``final / start``: the puck-target distance at the end over the one at the start;
- the return.

The same statistics for zero action, N(0, 0.3) noise around a still arm, the scripted controller and MPC (the
controllers of ``benchmarks/canada2d_baselines.py``) on the evaluation's starts are the reference lines.

    python benchmarks/canada2d_behaviour.py                          # 50k steps, about 25 min on one core
    python benchmarks/canada2d_behaviour.py --timesteps 3000 --eval-every 1000 --eval-episodes 3 --mpc-episodes 1 \
        --out /tmp/c2d
"""

import argparse
import csv
import os
import sys

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
import time
from typing import Any

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import RESULTS_DIR, benchmark_mpc_factory, markdown_table, meta_markdown, metadata, write_json

ENV_ID = "sb3_naf/Canada2d-v0"
#: observation slices of Canada2dEnv: blade xy, puck xy, target xy
BLADE, PUCK, TARGET = slice(9, 11), slice(11, 13), slice(15, 17)
#: puck displacement (m) from its start that counts as touched (canada2d_baselines.py's)
TOUCH_DISTANCE = 0.002
#: improvement (m) of the puck-target distance that counts as a strike
STRIKE_GAIN = 0.05
STATS = ("touched", "struck", "ever_on_target", "blade_distance", "final_over_start", "return")


def episode_stats(observations: np.ndarray, rewards: np.ndarray, successes: np.ndarray) -> dict[str, float]:
    """
    :param observations: (T + 1, 19) the episode's observations, the reset's first
    :param rewards: (T,) its rewards
    :param successes: (T,) ``info["is_success"]`` of its steps
    :return: the statistics :data:`STATS` of one episode
    """
    puck, target = observations[:, PUCK], observations[:, TARGET]
    distance = np.linalg.norm(puck - target, axis=1)
    return {
        "touched": float(np.max(np.linalg.norm(puck - puck[0], axis=1)) > TOUCH_DISTANCE),
        "struck": float(distance[-1] < distance[0] - STRIKE_GAIN),
        "ever_on_target": float(np.any(successes)),
        "blade_distance": float(np.mean(np.linalg.norm(observations[1:, BLADE] - puck[1:], axis=1))),
        "final_over_start": float(distance[-1] / distance[0]),
        "return": float(np.sum(rewards)),
    }


def mean_stats(records: list[dict[str, float]]) -> dict[str, float]:
    """:return: the mean of each statistic over episodes (NaN without episodes) and their number"""
    return {"episodes": len(records), **{k: float(np.mean([r[k] for r in records])) if records else np.nan for k in STATS}}


def run_policy(env: Any, act: Any, seeds: list[int], reset: Any = None) -> list[dict[str, float]]:
    """
    :param env: a Canada2d env (not vectorised)
    :param act: observation -> action (env units)
    :param seeds: one episode per env seed
    :param reset: called before each episode (a controller's reset)
    :return: one :func:`episode_stats` record per episode
    """
    records = []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        if reset is not None:
            reset()
        observations, rewards, successes, done = [obs], [], [], False
        while not done:
            obs, reward, terminated, truncated, info = env.step(act(obs))
            observations.append(obs)
            rewards.append(reward)
            successes.append(bool(info["is_success"]))
            done = terminated or truncated
        records.append(episode_stats(np.array(observations), np.array(rewards), np.array(successes)))
    return records


def references(seeds: list[int], mpc_episodes: int) -> dict[str, dict[str, float]]:
    """:return: :func:`mean_stats` of the fixed policies on ``seeds`` (MPC: the first ``mpc_episodes``)"""
    import gymnasium as gym

    env = gym.make(ENV_ID)
    rng = np.random.default_rng(0)
    out = {
        "zero action": mean_stats(run_policy(env, lambda o: np.zeros(3), seeds)),
        "N(0, 0.3) around a still arm": mean_stats(
            run_policy(env, lambda o: np.clip(rng.normal(0.0, 0.3, 3), -1.0, 1.0), seeds)
        ),
    }
    scripted = env.unwrapped.make_scripted_controller()  # type: ignore[attr-defined]
    out["scripted controller"] = mean_stats(run_policy(env, scripted, seeds, scripted.reset))
    if mpc_episodes:
        mpc = benchmark_mpc_factory()(env)  # benchmarks/acceleration.py's MPC-x controller
        out["MPC, true model (H = 20, 1 iteration)"] = mean_stats(
            run_policy(env, lambda o: mpc.predict(o)[0], seeds[:mpc_episodes], mpc.reset)
        )
        mpc.model.close()
    env.close()
    return out


def train(args: argparse.Namespace, seeds: list[int]) -> list[dict[str, Any]]:
    """Trains NAF; :return: one row per window of ``args.eval_every`` steps (training episodes, then greedy eval)"""
    import gymnasium as gym
    import torch as th
    from learning import build_experiment
    from stable_baselines3.common.callbacks import BaseCallback

    th.set_num_threads(1)
    experiment = build_experiment(args.algo, ENV_ID, args.seed)
    model = experiment.model
    eval_env = gym.make(ENV_ID)
    rows: list[dict[str, Any]] = []
    start = time.perf_counter()

    def greedy_action(observation: np.ndarray) -> np.ndarray:
        """mu(x) in env units, the observation normalised first where the zoo entry has ``normalize``"""
        vec_normalize = model.get_vec_normalize_env()
        if vec_normalize is not None:
            observation = vec_normalize.normalize_obs(observation)
        return model.predict(observation, deterministic=True)[0]

    class Recorder(BaseCallback):
        """Summarises each training episode (one env) and evaluates the greedy policy every ``eval_every`` steps."""

        def _on_training_start(self) -> None:
            self.window: list[dict[str, float]] = []
            # the first episode's reset observation (learn() has reset the env; resetting it again here would not)
            vec_normalize = self.model.get_vec_normalize_env()
            last = self.model._last_original_obs if vec_normalize is not None else self.model._last_obs  # type: ignore[attr-defined]
            self.observations = [np.array(last)[0]]
            self.rewards: list[float] = []
            self.successes: list[bool] = []

        def _on_step(self) -> bool:
            info = self.locals["infos"][0]
            done = bool(self.locals["dones"][0])
            # SB3 puts the terminal observation of a finished episode in info (new_obs is the next reset's); with
            # VecNormalize both are normalised, so the raw ones are read from the wrapper
            vec_normalize = self.model.get_vec_normalize_env()
            new_obs = self.locals["new_obs"][0] if vec_normalize is None else vec_normalize.get_original_obs()[0]
            terminal = info.get("terminal_observation")
            if done and vec_normalize is not None:
                terminal = vec_normalize.unnormalize_obs(terminal)
            self.observations.append(terminal if done else new_obs)
            reward = self.locals["rewards"] if vec_normalize is None else vec_normalize.get_original_reward()
            self.rewards.append(float(reward[0]))
            self.successes.append(bool(info.get("is_success", False)))
            if done:
                # the recorded rewards are the raw ones: their sum is the Monitor's episode return
                if "episode" in info and not np.isclose(sum(self.rewards), info["episode"]["r"], atol=1e-3):
                    raise RuntimeError(f"recorded return {sum(self.rewards)} != Monitor's {info['episode']['r']}")
                self.window.append(
                    episode_stats(np.array(self.observations), np.array(self.rewards), np.array(self.successes))
                )
                self.observations = [new_obs]
                self.rewards, self.successes = [], []
            if self.num_timesteps % args.eval_every == 0:
                greedy = run_policy(eval_env, greedy_action, seeds)
                row = {"timesteps": self.num_timesteps, "wall_s": time.perf_counter() - start}
                row.update({f"train_{k}": v for k, v in mean_stats(self.window).items()})
                row.update({f"greedy_{k}": v for k, v in mean_stats(greedy).items()})
                rows.append(row)
                print({k: round(v, 3) for k, v in row.items()}, flush=True)
                self.window = []
            return True

    assert experiment.model.n_envs == 1, "one training env"
    model.learn(args.timesteps, callback=[*experiment.callbacks, Recorder()])
    return rows


def plot(path: str, rows: list[dict[str, Any]], refs: dict[str, dict[str, float]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = ("struck", "touched", "blade_distance", "final_over_start")
    fig, axes = plt.subplots(1, len(keys), figsize=(16, 3.8))
    x = np.array([r["timesteps"] for r in rows]) / 1000
    for ax, key in zip(axes, keys, strict=True):
        ax.plot(x, [r[f"train_{key}"] for r in rows], label="NAF, training episodes (noisy)")
        ax.plot(x, [r[f"greedy_{key}"] for r in rows], label="NAF, greedy evaluation")
        for (name, ref), style in zip(refs.items(), (":", "-.", "--", (0, (1, 3))), strict=False):
            ax.axhline(ref[key], color="grey", ls=style, lw=1, label=name)
        ax.set_xlabel("env steps (k)")
        ax.set_title(key)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algo", default="naf", help="zoo_configs/naf.yml, or a benchmarks/configs/<algo>.yml")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--timesteps", type=int, default=50_000)
    parser.add_argument("--eval-every", type=int, default=5000)
    parser.add_argument("--eval-episodes", type=int, default=20)
    parser.add_argument("--mpc-episodes", type=int, default=10)
    parser.add_argument("--tag", default="canada2d_behaviour")
    parser.add_argument("--out", default=RESULTS_DIR)
    args = parser.parse_args()
    import sb3_naf  # noqa: F401  (registers the sb3_naf/ envs)

    seeds = list(range(1000, 1000 + args.eval_episodes))
    begin = time.process_time()
    refs = references(seeds, args.mpc_episodes)
    rows = train(args, seeds)
    out = os.path.join(args.out, args.tag)
    os.makedirs(args.out, exist_ok=True)
    with open(out + ".csv", "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    meta = metadata()
    write_json(out + ".json", {"meta": meta, "settings": vars(args), "references": refs, "rows": rows})
    plot(out + ".png", rows, refs)
    header = ["policy", "episodes", "struck (5 cm closer)", "touched", "ever on target", "blade-puck dist (m)",
              "final / start dist", "return"]  # fmt: skip

    def cells(name: str, s: dict[str, float]) -> list[Any]:
        return [name, s["episodes"], f"{s['struck']:.0%}", f"{s['touched']:.0%}", f"{s['ever_on_target']:.0%}",
                f"{s['blade_distance']:.3f}", f"{s['final_over_start']:.2f}", f"{s['return']:.2f}"]  # fmt: skip

    table = [cells(name, s) for name, s in refs.items()]
    for r in rows:
        for part, label in (("train", "training episodes"), ("greedy", "greedy")):
            s = {k[len(part) + 1 :]: v for k, v in r.items() if k.startswith(part + "_")}
            table.append(cells(f"NAF ({args.algo}) at {r['timesteps'] // 1000}k steps, {label}", s))
    with open(out + ".md", "w") as file:
        file.write(f"# What plain NAF does on {ENV_ID} while it trains\n\n{meta_markdown(meta)}\n\n")
        file.write(
            f"NAF ({args.algo}, seed {args.seed}), {args.timesteps} steps. Training episodes: every episode of the "
            f"{args.eval_every} steps before the row (the noisy behaviour policy). Greedy and the reference policies: "
            f"env seeds {seeds[0]}..{seeds[-1]} (MPC: the first {args.mpc_episodes}). struck: the puck ended at least "
            f"{STRIKE_GAIN * 100:.0f} cm closer to the target than it started; touched: it moved more than "
            f"{TOUCH_DISTANCE * 1000:.0f} mm; blade-puck dist: mean over the steps. "
            f"Total: {time.process_time() - begin:.0f} s CPU.\n\n"
        )
        file.write(markdown_table(header, table) + "\n")
    print(markdown_table(header, table))


if __name__ == "__main__":
    main()
