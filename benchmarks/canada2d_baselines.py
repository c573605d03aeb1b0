"""
Reference returns on ``sb3_naf/Canada2d-v0`` for reading learning runs: fixed policies, and the best-of-K evaluation
statistic of a policy that does nothing.

1. Fixed policies over ``--episodes`` (200) episodes from env seeds ``--seed``, ``--seed`` + 1, ...: zero action, Gaussian
   noise N(0, 0.1) and N(0, 0.3) around a still arm (clipped; what NAF's exploration adds to mu = 0), the env's
   scripted controller, and MPC on the true model (``--mpc-episodes`` (10), the first of the same seeds; the controller of
   ``benchmarks/acceleration.py``'s MPC-x variants and ``benchmarks/mpc.py``: H = 20, one iLQG iteration per step,
   5 line-search steps, forward differences). Per policy: return (mean ± std), the reward terms ``info`` reports,
   the return minus zero action's on the same starts, the fractions of episodes whose puck was ever / at the end
   within the success radius of the target, the final puck-target distance, and the fraction of episodes whose puck
   moved more than 2 mm from its start (touched; with zero action only the starts where the stick overlaps the puck).
2. Zero action under the learning benchmarks' evaluation protocol, through their own code (``learning.make_eval_env``
   and ``learning.evaluate``): one eval env reset once with seed 20000 + s (``benchmarks/acceleration.py``) or
   10000 + s (``benchmarks/learning.py`` and ``benchmarks/exploration.py``), then consecutive evaluations of
   ``--eval-episodes`` episodes, the best evaluation mean kept. The env's starts do not depend on the actions, so
   these evaluations see exactly the starts that the committed learning runs' evaluations saw
   (``results/acceleration_canada2d_runs`` and ``results/exploration_domains_runs``): each run's best is set next to
   zero action's best of as many evaluations on the same starts, and the mean over evaluations of the paired
   difference (run - zero). ``--streams`` (10) more eval envs (seeds 50000, ...) give the distribution of zero action's
   best-of-K; P(zero >= run) = 1 - F(run best)^K with F the empirical distribution of all zero-action evaluation means
   (evaluations are independent draws of starts).

    python benchmarks/canada2d_baselines.py              # about 3 min CPU; writes benchmarks/results/canada2d_baselines.*
    python benchmarks/canada2d_baselines.py --episodes 5 --mpc-episodes 1 --evals 10 --streams 1 --out /tmp/c2d
"""

import argparse
import csv
import glob
import os
import sys

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
import time
from typing import Any

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import RESULTS_DIR, benchmark_mpc_factory, markdown_table, meta_markdown, metadata, write_json

ENV_ID = "sb3_naf/Canada2d-v0"
POLICIES = ("zero", "normal0.1", "normal0.3", "scripted", "mpc")
LABELS = {
    "zero": "zero action",
    "normal0.1": "N(0, 0.1) around a still arm",
    "normal0.3": "N(0, 0.3) around a still arm",
    "scripted": "scripted controller",
    "mpc": "MPC, true model (H = 20, 1 iteration)",
}
TERMS = ("reward_dist", "reward_blade", "reward_ctrl", "reward_success")
#: puck displacement (m) from its start that counts as touched
TOUCH_DISTANCE = 0.002
#: committed learning runs on Canada2d: (name, run folder under the results folder, eval-env seed offset, return column)
RUN_SOURCES = (
    ("acceleration_canada2d", "acceleration_canada2d_runs", 20_000, "eval_mean"),
    ("exploration_domains", "exploration_domains_runs", 10_000, "mean_return"),
)
#: eval-env seeds of the extra zero-action streams: 50000, 50001, ...
STREAM_SEED = 50_000


def fixed_policy(policy: str, episodes: int, seed: int) -> list[dict[str, Any]]:
    """:return: one record per episode (env seeds seed, seed + 1, ...) of ``policy``"""
    import gymnasium as gym

    env = gym.make(ENV_ID)
    base: Any = env.unwrapped
    controller: Any = None
    if policy == "scripted":
        controller = base.make_scripted_controller()
    elif policy == "mpc":
        # benchmarks/acceleration.py's MPC-x controller (= benchmarks/mpc.py's make_mpc with its defaults)
        controller = benchmark_mpc_factory()(env)
    rng = np.random.default_rng(seed)
    records = []
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed + episode)
        if controller is not None:
            controller.reset()
        puck0 = base.data.qpos[3:5].copy()
        start_distance = float(np.linalg.norm(puck0 - base.data.qpos[5:7]))
        total, terms, ever, touched, done, info = 0.0, dict.fromkeys(TERMS, 0.0), False, False, False, {}
        while not done:
            if policy == "zero":
                action = np.zeros(3)
            elif policy.startswith("normal"):
                action = np.clip(rng.normal(0.0, float(policy[len("normal") :]), 3), -1.0, 1.0)
            elif policy == "mpc":
                action = controller.predict(obs)[0]
            else:
                action = controller(obs)
            obs, reward, terminated, truncated, info = env.step(action)
            total += float(reward)
            for key in TERMS:
                terms[key] += float(info[key])
            ever |= bool(info["is_success"])
            touched |= bool(np.linalg.norm(base.data.qpos[3:5] - puck0) > TOUCH_DISTANCE)
            done = terminated or truncated
        records.append(
            {
                "policy": policy,
                "seed": seed + episode,
                "return": total,
                **terms,
                "ever_on_target": ever,
                "end_on_target": bool(info["is_success"]),
                "start_distance": start_distance,
                "final_distance": float(np.linalg.norm(base.data.qpos[3:5] - base.data.qpos[5:7])),
                "touched": touched,
            }
        )
    if policy == "mpc":
        controller.model.close()
    env.close()
    return records


class ZeroPolicy:
    """Zero action, in the form ``learning.evaluate`` takes (``predict``, ``get_env``)."""

    def get_env(self) -> None:
        return None

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: Any = None, deterministic: bool = True):
        return np.zeros((len(observation), 3), dtype=np.float32), None


def zero_evaluations(eval_seeds: dict[int, int], eval_episodes: int) -> dict[int, list[float]]:
    """
    :param eval_seeds: eval-env seed -> number of consecutive evaluations
    :return: eval-env seed -> zero action's evaluation means, by ``learning.make_eval_env`` + ``learning.evaluate``
    """
    from learning import build_experiment, evaluate, make_eval_env

    experiments: dict[int, Any] = {}
    means = {}
    for eval_seed, count in eval_seeds.items():
        # the runs built their experiment with the run's seed (the eval env's seed less the offset); extra streams: 0
        run_seed = eval_seed % 10_000 if eval_seed < STREAM_SEED else 0
        if run_seed not in experiments:
            experiments[run_seed] = build_experiment("naf", ENV_ID, run_seed)
        env = make_eval_env(experiments[run_seed], eval_seed)
        means[eval_seed] = [evaluate(ZeroPolicy(), env, eval_episodes)[0] for _ in range(count)]
        env.close()
    return means


def learning_runs(runs_dir: str) -> list[dict[str, Any]]:
    """:return: the committed Canada2d learning runs: source, variant, seed, eval-env seed, evaluation means"""
    runs = []
    prefix = ENV_ID.replace("/", "_") + "_"
    for source, folder, offset, column in RUN_SOURCES:
        for path in sorted(glob.glob(os.path.join(runs_dir, folder, prefix + "*.csv"))):
            name = os.path.basename(path)[len(prefix) : -len(".csv")]
            variant, seed = name.rsplit("_seed", 1)
            with open(path) as file:
                values = [float(row[column]) for row in csv.DictReader(file)]
            runs.append(
                {
                    "source": source,
                    "variant": variant,
                    "seed": int(seed),
                    "eval_seed": offset + int(seed),
                    "file": os.path.relpath(path, runs_dir),
                    "evals": values,
                }
            )
    return runs


def p_zero_at_least(value: float, k: int, pooled: np.ndarray) -> float:
    """:return: P(best of k zero-action evaluations >= value) = 1 - F(value)^k, F the empirical CDF of ``pooled``"""
    return float(1.0 - np.mean(pooled < value) ** k)


def plot(path: str, pooled: np.ndarray, blocks: dict[int, list[float]], runs: list[dict], summary: list[dict]) -> None:
    """
    Left: zero action's best-of-K as distribution functions, F(x)^K from all its evaluation means (dots: best of
    disjoint blocks of K consecutive evaluations), with each learning run's best on its K's curve. Right: fixed policies.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (left, right) = plt.subplots(1, 2, figsize=(13, 4.8), gridspec_kw={"width_ratios": [3, 2]})
    x = np.linspace(pooled.min() - 1.0, max(pooled.max(), max((r["best"] for r in runs), default=pooled.max())) + 1.0, 400)
    cdf = np.mean(pooled[None, :] <= x[:, None], axis=1)
    left.plot(x, cdf, color="0.5", label=f"zero action, one evaluation ({len(pooled)} evaluations)")
    colors = {10: "tab:blue", 50: "tab:orange"}
    for k in sorted({*blocks, *(r["k"] for r in runs)}):
        color = colors.get(k, "tab:gray")
        left.plot(x, cdf**k, color=color, label=f"zero action, best of {k}: F(x)^{k}")
        if k in blocks:
            left.plot(blocks[k], np.full(len(blocks[k]), -0.03), "|", color=color, ms=10)
        for run in (r for r in runs if r["k"] == k):
            marker = "v" if run["source"] == "acceleration_canada2d" else "o"
            left.plot(run["best"], np.mean(pooled <= run["best"]) ** k, marker, color=color, mec="k", ms=7)
    left.plot([], [], "vw", mec="k", label="learning run best (acceleration_canada2d)")
    left.plot([], [], "ow", mec="k", label="learning run best (exploration_domains)")
    left.plot([], [], "|k", ms=10, label="zero action: best of disjoint blocks of K evaluations")
    left.set_ylim(-0.06, 1.02)
    left.set_xlabel("evaluation mean return (10 episodes)")
    left.set_ylabel("P(zero action's best-of-K <= x)")
    left.set_title("Learning runs' best evaluation vs zero action's best-of-K (same protocol)", fontsize=10)
    left.legend(fontsize=7, loc="upper left")
    x_bars = np.arange(len(summary))
    means = [row["return_mean"] for row in summary]
    sems = [row["return_std"] / np.sqrt(row["episodes"]) for row in summary]
    palette = {"zero": "0.6", "normal0.1": "tab:green", "normal0.3": "tab:olive", "scripted": "tab:blue", "mpc": "tab:orange"}
    right.bar(x_bars, means, yerr=sems, color=[palette[row["policy"]] for row in summary], capsize=3)
    for xi, row in zip(x_bars, summary, strict=True):
        right.text(xi, 1.0, f"{100 * row['end_on_target']:.0f}%", ha="center", fontsize=8)
    right.axhline(0.0, color="k", lw=0.5)
    right.set_ylim(min(0.0, min(means) - max(sems) - 5), max(4.0, max(means) + max(sems) + 4))
    right.set_xticks(x_bars, [f"{row['policy']}\n({row['episodes']} ep.)" for row in summary], fontsize=8)
    right.set_ylabel("return, mean ± s.e.")
    right.set_title("Fixed policies (label: puck on target at the end)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--policies", nargs="+", default=list(POLICIES), choices=POLICIES)
    parser.add_argument("--episodes", type=int, default=200, help="episodes per fixed policy (MPC: --mpc-episodes)")
    parser.add_argument("--mpc-episodes", type=int, default=10)
    parser.add_argument("--seed", type=int, default=1000, help="fixed policies' episodes use env seeds seed, seed+1, ...")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="run seeds s of the eval protocol")
    parser.add_argument("--evals", type=int, default=50, help="zero-action evaluations per acceleration.py stream (K)")
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--streams", type=int, default=10, help="extra zero-action streams of --evals evaluations")
    parser.add_argument("--runs-dir", default=RESULTS_DIR, help="folder holding the learning runs' *_runs folders")
    parser.add_argument("--out", default=RESULTS_DIR)
    args = parser.parse_args()
    if args.evals < 10:
        parser.error("--evals must be at least 10 (the best-of-10 statistic)")
    import torch as th

    th.set_num_threads(1)
    import sb3_naf  # noqa: F401  (registers the envs)

    cpu_start = time.process_time()
    # 1. fixed policies
    records: list[dict[str, Any]] = []
    summary = []
    for policy in args.policies:
        start = time.process_time()
        episodes = args.mpc_episodes if policy == "mpc" else args.episodes
        records += fixed_policy(policy, episodes, args.seed)
        cpu = time.process_time() - start
        print(f"{policy}: {episodes} episodes, {cpu:.1f} s CPU", flush=True)
    zero_by_seed = {r["seed"]: r["return"] for r in records if r["policy"] == "zero"}
    for policy in args.policies:
        rows = [r for r in records if r["policy"] == policy]
        returns = np.array([r["return"] for r in rows])
        paired = [r["return"] - zero_by_seed[r["seed"]] for r in rows if r["seed"] in zero_by_seed]
        summary.append(
            {
                "policy": policy,
                "episodes": len(rows),
                "seeds": f"{rows[0]['seed']}..{rows[-1]['seed']}",
                "return_mean": float(returns.mean()),
                "return_std": float(returns.std()),
                "paired_vs_zero": float(np.mean(paired)) if paired else None,
                **{key: float(np.mean([r[key] for r in rows])) for key in TERMS},
                "ever_on_target": float(np.mean([r["ever_on_target"] for r in rows])),
                "end_on_target": float(np.mean([r["end_on_target"] for r in rows])),
                "start_distance": float(np.mean([r["start_distance"] for r in rows])),
                "final_distance": float(np.mean([r["final_distance"] for r in rows])),
                "touched": float(np.mean([r["touched"] for r in rows])),
            }
        )

    # 2. zero action under the evaluation protocols, on the learning runs' own eval streams and on extra streams
    runs = learning_runs(args.runs_dir)
    wanted = {20_000 + s: args.evals for s in args.seeds}
    for run in runs:
        wanted[run["eval_seed"]] = max(wanted.get(run["eval_seed"], 0), len(run["evals"]))
    wanted.update({STREAM_SEED + i: args.evals for i in range(args.streams)})
    start = time.process_time()
    zero = zero_evaluations(wanted, args.eval_episodes)
    cpu = time.process_time() - start
    print(f"zero-action evaluations: {sum(wanted.values())} x {args.eval_episodes} episodes, {cpu:.1f} s CPU", flush=True)
    pooled = np.concatenate([np.array(v) for v in zero.values()])
    # evaluations are independent draws of starts: best of disjoint blocks of K consecutive evaluations of every stream
    blocks = {
        k: [float(np.max(values[i : i + k])) for values in zero.values() for i in range(0, len(values) - k + 1, k)]
        for k in sorted({10, args.evals})
    }
    protocol_rows = []
    for s in args.seeds:
        values = zero[20_000 + s]
        row = {
            "seed": s,
            "eval_seed": 20_000 + s,
            "mean_of_evals": float(np.mean(values[: args.evals])),
            "best_of_10": float(np.max(values[:10])),
            "best_of_k": float(np.max(values[: args.evals])),
        }
        if 10_000 + s in zero:
            row["learning_protocol_best_of_10"] = float(np.max(zero[10_000 + s][:10]))
        protocol_rows.append(row)
    for run in runs:
        k = len(run["evals"])
        values = np.array(run["evals"])
        reference = np.array(zero[run["eval_seed"]][:k])
        run.update(
            k=k,
            best=float(values.max()),
            mean=float(values.mean()),
            last=float(values[-1]),
            zero_best=float(reference.max()),
            zero_mean=float(reference.mean()),
            paired_mean=float(np.mean(values - reference)),
            p_zero_at_least=p_zero_at_least(float(values.max()), k, pooled),
        )
    variants = []
    for source, variant in dict.fromkeys((r["source"], r["variant"]) for r in runs):
        group = [r for r in runs if r["source"] == source and r["variant"] == variant]

        def ms(key: str, group: list[dict] = group) -> tuple[float, float]:
            return float(np.mean([r[key] for r in group])), float(np.std([r[key] for r in group]))

        variants.append(
            {
                "source": source,
                "variant": variant,
                "seeds": [r["seed"] for r in group],
                "k": sorted({r["k"] for r in group}),
                **{
                    f"{key}_{stat}": value
                    for key in ("best", "zero_best", "mean", "zero_mean", "paired_mean")
                    for stat, value in zip(("mean", "std"), ms(key), strict=True)
                },
                "best_minus_zero_best": float(np.mean([r["best"] - r["zero_best"] for r in group])),
                "best_over_zero_best": float(np.mean([r["best"] / r["zero_best"] for r in group])),
                "p_zero_at_least_mean": float(np.mean([r["p_zero_at_least"] for r in group])),
            }
        )
    total_cpu = time.process_time() - cpu_start

    # outputs
    meta = metadata("cpu")
    stem = os.path.join(args.out, "canada2d_baselines")
    write_json(
        stem + ".json",
        {
            "meta": meta,
            "settings": vars(args),
            "cpu_seconds": total_cpu,
            "fixed_policies": summary,
            "episodes": records,
            "zero_protocol": protocol_rows,
            "zero_evaluations": {str(seed): values for seed, values in zero.items()},
            "zero_best_of_k_blocks": {str(k): values for k, values in blocks.items()},
            "learning_runs": runs,
            "learning_variants": variants,
        },
    )
    with open(stem + ".csv", "w", newline="") as file:
        fields = [key for key in summary[0] if key != "policy"]
        run_fields = ["k", "best", "zero_best", "mean", "zero_mean", "paired_mean", "p_zero_at_least"]
        writer = csv.DictWriter(file, fieldnames=["table", "name", *fields, *run_fields])
        writer.writeheader()
        for row in summary:
            writer.writerow({"table": "fixed_policy", "name": row["policy"], **{key: row[key] for key in fields}})
        for run in runs:
            name = f"{run['source']}:{run['variant']}:seed{run['seed']}"
            writer.writerow({"table": "learning_run", "name": name, **{key: run[key] for key in run_fields}})
    plot(stem + ".png", pooled, blocks, runs, summary)

    def pm(mean: float, std: float) -> str:
        return f"{mean:.2f} ± {std:.2f}"

    def pct(value: float) -> str:
        return f"{100 * value:.0f}%"

    policy_table = markdown_table(
        [
            "policy",
            "episodes",
            "return",
            "return - zero's (same starts)",
            "dist term",
            "blade term",
            "ctrl term",
            "success term",
            "ever on target",
            "on target at the end",
            "final distance (start)",
            "puck touched",
        ],
        [
            [
                LABELS[r["policy"]],
                f"{r['episodes']} (seeds {r['seeds']})",
                pm(r["return_mean"], r["return_std"]),
                "" if r["paired_vs_zero"] is None or r["policy"] == "zero" else f"{r['paired_vs_zero']:+.2f}",
                *(f"{r[key]:.2f}" for key in TERMS),
                pct(r["ever_on_target"]),
                pct(r["end_on_target"]),
                f"{r['final_distance']:.3f} ({r['start_distance']:.3f})",
                pct(r["touched"]),
            ]
            for r in summary
        ],
    )
    k_max = args.evals
    protocol_table = markdown_table(
        [
            "seed s",
            "mean of evaluations (eval env 20000 + s)",
            "best of 10",
            f"best of {k_max}",
            "best of 10, learning.py's eval env 10000 + s",
        ],
        [
            [
                r["seed"],
                f"{r['mean_of_evals']:.2f}",
                f"{r['best_of_10']:.2f}",
                f"{r['best_of_k']:.2f}",
                f"{r['learning_protocol_best_of_10']:.2f}" if "learning_protocol_best_of_10" in r else "",
            ]
            for r in protocol_rows
        ]
        + [
            [
                f"all {len(zero)} streams, disjoint blocks ({len(blocks[10])} of 10, {len(blocks[k_max])} of {k_max})",
                f"{np.mean(pooled):.2f} (sd of one evaluation {np.std(pooled):.2f})",
                pm(float(np.mean(blocks[10])), float(np.std(blocks[10]))),
                pm(float(np.mean(blocks[k_max])), float(np.std(blocks[k_max]))),
                "",
            ]
        ],
    )
    variant_table = markdown_table(
        [
            "learning run (committed)",
            "seeds",
            "evaluations K",
            "run best",
            "zero action best-of-K, same starts",
            "run best - zero best",
            "run best / zero best",
            "mean of evaluations: run / zero",
            "run - zero per evaluation (same starts)",
            "P(zero best-of-K ≥ run best)",
        ],
        [
            [
                f"{v['source']}: `{v['variant']}`",
                len(v["seeds"]),
                "/".join(str(k) for k in v["k"]),
                pm(v["best_mean"], v["best_std"]),
                pm(v["zero_best_mean"], v["zero_best_std"]),
                f"{v['best_minus_zero_best']:+.2f}",
                f"{v['best_over_zero_best']:.2f}",
                f"{v['mean_mean']:.2f} / {v['zero_mean_mean']:.2f}",
                pm(v["paired_mean_mean"], v["paired_mean_std"]),
                f"{v['p_zero_at_least_mean']:.2f}",
            ]
            for v in variants
        ],
    )
    run_table = markdown_table(
        ["run file", "K", "run best", "zero best-of-K", "difference", "run mean", "zero mean", "paired mean", "P(zero ≥ run)"],
        [
            [
                f"`{r['file']}`",
                r["k"],
                f"{r['best']:.2f}",
                f"{r['zero_best']:.2f}",
                f"{r['best'] - r['zero_best']:+.2f}",
                f"{r['mean']:.2f}",
                f"{r['zero_mean']:.2f}",
                f"{r['paired_mean']:+.2f}",
                f"{r['p_zero_at_least']:.2f}",
            ]
            for r in runs
        ],
    )
    by = {r["policy"]: r for r in summary}
    statement = statement_paragraph(by, variants, blocks, pooled, k_max)
    markdown = "\n".join(
        [
            f"# Baselines on {ENV_ID}: fixed policies and zero action's best-of-K",
            "",
            meta_markdown(meta),
            "",
            f"Total: {total_cpu:.0f} s CPU.",
            "",
            statement,
            "",
            "## Fixed policies",
            "",
            f"Episodes from env seeds {args.seed}.. (100 steps each; MPC: the first {args.mpc_episodes} of them); return = "
            "undiscounted sum, mean ± std over episodes; the terms are the sums of `info`'s reward terms; 'return - zero's' "
            "is the mean over episodes of the return minus zero action's from the same start; on target = puck within "
            "the 3 cm success radius (`info['is_success']`); distances in m, mean over episodes; touched = the puck moved "
            f"more than {1000 * TOUCH_DISTANCE:.0f} mm from its start (with zero action: starts where the stick overlaps "
            "the puck). Noise policies: clip(N(0, σ²)) per action component, independent per step.",
            "",
            policy_table,
            "",
            "## Zero action under the learning benchmarks' evaluation protocol",
            "",
            f"`learning.make_eval_env` + `learning.evaluate`: the eval env reset once with seed 20000 + s "
            f"(`benchmarks/acceleration.py`) or 10000 + s (`benchmarks/learning.py`, `benchmarks/exploration.py`), then "
            f"consecutive evaluations of {args.eval_episodes} deterministic episodes (one every 1000 samples in "
            "acceleration.py: 10 evaluations at 10k samples, 50 at 50k; one every 2000 steps in exploration_domains: 10 at "
            f"20k); best = the best evaluation mean. Extra streams: eval env seeds {STREAM_SEED}.., {k_max} evaluations each.",
            "",
            protocol_table,
            "",
            "## Learning runs' best vs zero action's best-of-K",
            "",
            "Every committed Canada2d run CSV (`results/acceleration_canada2d_runs/`, `results/exploration_domains_runs/`); "
            "K = the run's number of evaluations; zero action is evaluated on the same eval env stream, so its K "
            "evaluations see exactly the run's starts (the starts do not depend on the actions). Mean ± std over seeds; "
            "returns are negative, so a ratio above 1 is a run below zero action. 'run - zero per evaluation' is the mean "
            "over the K evaluations of the paired difference, the start distance removed: learning shows as a positive "
            "value. P(zero best-of-K ≥ run best) = 1 - F(run best)^K, F the empirical distribution of all "
            f"{len(pooled)} zero-action evaluation means (mean over seeds).",
            "",
            variant_table,
            "",
            "Per run:",
            "",
            run_table,
            "",
            "![](canada2d_baselines.png)",
            "",
        ]
    )
    with open(stem + ".md", "w") as file:
        file.write(markdown)
    print(markdown)


def statement_paragraph(by: dict, variants: list[dict], blocks: dict[int, list[float]], pooled: np.ndarray, k: int) -> str:
    """The md's plain statement of what the numbers show, filled in from this run's numbers."""
    parts = []
    if "zero" in by:
        zero = by["zero"]
        text = (
            f"On Canada2d the start sets the return: doing nothing scores {zero['return_mean']:.2f} ± "
            f"{zero['return_std']:.2f} (-100 x the start distance, {zero['start_distance']:.3f} m on average, plus the "
            "blade term)"
        )
        noise = [p for p in ("normal0.1", "normal0.3") if p in by]
        if noise:
            text += ", and noise around a still arm changes it little (" + ", ".join(
                f"std {p[len('normal'):]}: {by[p]['paired_vs_zero']:+.2f} on the same starts, puck on target at the end "
                f"in {100 * by[p]['end_on_target']:.0f}% of episodes"
                for p in noise
            )
            text += ")"
        good = [p for p in ("scripted", "mpc") if p in by]
        if good:
            text += "; the controllers that push the puck to the target gain " + " and ".join(
                f"{by[p]['paired_vs_zero']:+.2f} ({LABELS[p]}, on target at the end in "
                f"{100 * by[p]['end_on_target']:.0f}%)"
                for p in good
            )
        parts.append(text + ".")
    mean = float(np.mean(pooled))
    parts.append(
        f"Under the learning benchmarks' evaluation protocol one 10-episode evaluation of zero action has sd "
        f"{np.std(pooled):.2f} around {mean:.2f}, so its best of 10 evaluations is {np.mean(blocks[10]):.2f} and its "
        f"best of {k} {np.mean(blocks[k]):.2f} on average (sd {np.std(blocks[10]):.2f} and "
        f"{np.std(blocks[k]):.2f}): a best evaluation in that band is what doing nothing scores."
    )
    if variants:
        below = sum(v["paired_mean_mean"] <= 0 for v in variants)
        parts.append(
            "A learning run's best evaluation must be read against zero action's best of as many evaluations on the "
            "same starts: for the committed runs, run best - zero best is "
            + ", ".join(
                f"{v['best_minus_zero_best']:+.2f} ({v['variant']}, K = {'/'.join(map(str, v['k']))})" for v in variants
            )
            + "; evaluation by evaluation on the same starts the runs average "
            f"{min(v['paired_mean_mean'] for v in variants):+.2f} to {max(v['paired_mean_mean'] for v in variants):+.2f} "
            f"against zero action ({below} of {len(variants)} variants at or below it)."
        )
    return " ".join(parts)


if __name__ == "__main__":
    main()
