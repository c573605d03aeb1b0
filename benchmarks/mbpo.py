"""
MBPO's recipe (:func:`sb3_naf.callbacks.recipes.mbpo`) against plain SAC on a Gymnasium MuJoCo task MBPO reported,
side by side, every real step counted: the public anchor of model-based acceleration with a learned model.

Both runs start learning after the same random steps (MBPO's config for the task: 500 on InvertedPendulum, 5000 on
Hopper; ``--learning-starts`` overrides), with the same ``--net-arch`` (default 64 x 64 against SB3's and MBPO's
256 x 256: MBPO's 20 updates per step on 256 x 256 take about 1 s per real step on a 2-core machine). SAC: SB3's
defaults otherwise (one update per env step, target entropy -dim(A)). MBPO: the recipe (ensemble 7/5 of 4 x 200,
refit every 250 steps, 400 rollouts per env step, ``real_ratio`` 0.05) with MBPO's own config of the task
(``mbpo_task_kwargs``: InvertedPendulum: rollout length 1, 10 updates per env step, target entropy -0.05, an
imagined store of one 250-step epoch; Hopper: its rollout-length schedule, 20 updates); ``--rollout-length`` and
``--updates`` override.

Writes ``results/<tag>.{md,csv,json,png}`` and one CSV per run under ``results/<tag>_runs/`` (resumable).

    python benchmarks/mbpo.py --env InvertedPendulum-v5 --samples 6000 --seeds 0 1 2 --jobs 2
"""

import argparse
import csv
import os
import sys
import time
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from acceleration import first_reaching, load_runs, run_path  # the same run files, rows and threshold rule
from common import RESULTS_DIR, budget_evaluation, markdown_table, meta_markdown, metadata, write_json
from runner import add_arguments as add_runner_arguments
from runner import run_grid

FIELDS = ["samples", "eval_mean", "eval_std", "imagined", "wall_s", "fit_s", "rollout_s"]
VARIANTS = ("sac", "sac_mbpo")
LABELS = {"sac": "SAC", "sac_mbpo": "SAC + MBPO recipe (ensemble imagination)"}


def recipe_settings(args: argparse.Namespace) -> dict[str, Any]:
    """
    MBPO's settings for ``args.env`` (``mbpo_task_kwargs``: its per-task config), with the command line's
    ``--learning-starts``, ``--rollout-length`` and ``--updates`` where given; ``learning_starts`` is both runs'.
    """
    from sb3_naf.callbacks.recipes import mbpo_task_kwargs

    task = mbpo_task_kwargs(args.env)
    task.setdefault("learning_starts", 5000)  # the recipe's default (MBPO's Hopper)
    for key, value in (
        ("learning_starts", args.learning_starts),
        ("rollout_length", args.rollout_length),
        ("gradient_steps", args.updates),
    ):
        if value is not None:
            task[key] = value
    return task


def beyond(steps: Any) -> np.ndarray:
    """:return: the steps to a threshold with the seeds that never reached it (NaN) as beyond the budget (inf)"""
    steps = np.asarray(steps, dtype=float)
    return np.where(np.isfinite(steps), steps, np.inf)


def budget(args: argparse.Namespace, variant: str) -> int:
    """:return: the real steps of the variant: ``--baseline-samples`` for SAC where given, else ``--samples``"""
    return int(args.baseline_samples) if variant == "sac" and args.baseline_samples else int(args.samples)


def describe(task: dict[str, Any]) -> str:
    """:return: the recipe's settings in words (a schedule of the rollout length as its lengths at 0 and 1e6 steps)"""
    parts = []
    for key, value in task.items():
        if callable(value):
            value = f"schedule {value(0)} .. {value(10**6)}"
        parts.append(f"{key} {value}")
    return ", ".join(parts)


def run_one(env_id: str, variant: str, seed: int, args: argparse.Namespace, path: str) -> str:
    """One run: evaluated every ``args.eval_every`` real steps until ``args.samples``; rows to ``path``."""
    import gymnasium as gym
    import torch as th
    from stable_baselines3 import SAC
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.monitor import Monitor

    from sb3_naf.callbacks.recipes import mbpo

    th.set_num_threads(1)
    if os.path.exists(path):
        return path  # resume: finished earlier
    imagination = None
    task = recipe_settings(args)
    kwargs: dict[str, Any] = {"learning_starts": task.pop("learning_starts"), "seed": seed}
    if args.net_arch:
        kwargs["policy_kwargs"] = {"net_arch": list(args.net_arch)}
    if variant == "sac_mbpo":
        model, imagination = mbpo(env_id, **task, **kwargs)
    else:
        model = SAC("MlpPolicy", env_id, **kwargs)
    eval_env = Monitor(gym.make(env_id))
    eval_env.reset(seed=seed + 20_000)
    rows: list[dict[str, Any]] = []
    start = time.perf_counter()

    def record(algo: Any, n_samples: int) -> None:
        mean, std = evaluate_policy(algo, eval_env, n_eval_episodes=args.eval_episodes, deterministic=True)
        rows.append(
            {
                "samples": n_samples,
                "eval_mean": float(mean),
                "eval_std": float(std),
                "imagined": imagination.n_transitions if imagination else 0,
                "wall_s": time.perf_counter() - start,
                "fit_s": imagination.fit_seconds if imagination else 0.0,
                "rollout_s": imagination.rollout_seconds if imagination else 0.0,
            }
        )
        print(f"{env_id} {variant} seed {seed}: {rows[-1]}", flush=True)

    callbacks: list[Any] = [imagination] if imagination else []
    samples = budget(args, variant)
    callbacks.append(budget_evaluation(lambda algo: algo.num_timesteps, samples, args.eval_every, record))
    model.learn(samples, callback=callbacks)
    tmp = path + ".tmp"
    with open(tmp, "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=FIELDS)
        writer.writeheader()
        writer.writerows(rows)
    os.replace(tmp, path)
    return path


def aggregate(args: argparse.Namespace, run_dir: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = load_runs(run_dir, args.env, list(VARIANTS), args.seeds)
    base = runs.get("sac")
    # SAC's threshold: within 5% of its mean best return, as benchmarks/acceleration.py's plain-NAF threshold (or
    # --threshold)
    threshold = float(np.mean([max(r["eval_mean"] for r in rows) for rows in base])) if base else float("nan")
    threshold -= 0.05 * abs(threshold)
    if args.threshold is not None:
        threshold = float(args.threshold)
    # medians over all seeds, a seed that never reached the threshold counted as beyond the budget (inf), as
    # learned_models.py's summary: finite when more than half the seeds reached it
    sac_steps = float(np.median(beyond([first_reaching(rows, threshold) for rows in base]))) if base else float("nan")
    records, table = [], []
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for variant, seed_runs in runs.items():
        bests = np.array([max(row["eval_mean"] for row in rows) for rows in seed_runs])
        finals = np.array([rows[-1]["eval_mean"] for rows in seed_runs])
        reach = np.array([first_reaching(rows, threshold) for rows in seed_runs])
        reached = reach[np.isfinite(reach)]
        median = float(np.median(beyond(reach)))
        per_step = [rows[-1]["wall_s"] / rows[-1]["samples"] for rows in seed_runs]
        fit_share = [rows[-1]["fit_s"] / rows[-1]["wall_s"] for rows in seed_runs]
        record = {
            "variant": variant,
            "seeds": len(seed_runs),
            "samples": int(seed_runs[0][-1]["samples"]),
            "best": bests.tolist(),
            "final": finals.tolist(),
            "steps_to_sac_threshold": reach.tolist(),
            "median_steps_to_sac_threshold": median,
            "ratio_to_sac": median / sac_steps if np.isfinite(median) and np.isfinite(sac_steps) else None,
            # (medians over all seeds: a seed short of the threshold counted as beyond its budget)
            "wall_ms_per_real_step": 1000 * float(np.mean(per_step)),
            "fit_share_of_wall": float(np.mean(fit_share)),
            "fit_s_per_run": float(np.mean([rows[-1]["fit_s"] for rows in seed_runs])),
            "imagined_per_run": float(np.mean([rows[-1]["imagined"] for rows in seed_runs])),
        }
        records.append(record)
        table.append(
            [
                LABELS[variant],
                len(seed_runs),
                record["samples"],
                f"{bests.mean():.1f} ± {bests.std():.1f}",
                " / ".join(f"{v:.0f}" for v in finals),
                f"{len(reached)}/{len(reach)}" + (f", median {np.median(reached):.0f}" if len(reached) else ""),
                f"{record['ratio_to_sac']:.2f}" if record["ratio_to_sac"] is not None else "",
                f"{record['wall_ms_per_real_step']:.1f}",
                f"{record['fit_s_per_run']:.0f} ({100 * record['fit_share_of_wall']:.0f}%)",
                f"{record['imagined_per_run']:.0f}",
            ]
        )
        n = min(len(rows) for rows in seed_runs)
        x = np.array([row["samples"] for row in seed_runs[0][:n]])
        curves = np.array([[row["eval_mean"] for row in rows[:n]] for rows in seed_runs])
        ax.plot(x, curves.mean(axis=0), label=LABELS[variant])
        ax.fill_between(x, curves.mean(axis=0) - curves.std(axis=0), curves.mean(axis=0) + curves.std(axis=0), alpha=0.15)
    if base:
        ax.axhline(threshold, color="grey", lw=0.8, ls="--", label="threshold")
    ax.set_xlabel("real env steps")
    ax.set_ylabel(f"evaluation return ({args.eval_episodes} episodes), mean ± std over seeds")
    ax.set_title(f"{args.env}: MBPO's recipe against SAC")
    ax.legend(fontsize=8)
    fig.tight_layout()
    out = os.path.join(args.out, args.tag)
    fig.savefig(out + ".png", dpi=110)
    header = [
        "run",
        "seeds",
        "real steps",
        "best return",
        "final returns",
        "reached SAC's threshold (steps)",
        "steps / SAC's",
        "wall ms per real step",
        "model fit s per run (share of wall)",
        "imagined transitions",
    ]
    meta = metadata()
    meta["machine"]["workers"] = args.jobs
    settings = {k: v for k, v in vars(args).items() if k != "aggregate_only"}
    write_json(out + ".json", {"meta": meta, "settings": settings, "results": records, "sac_threshold": threshold})
    with open(out + ".csv", "w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(header)
        writer.writerows(table)
    with open(out + ".md", "w") as file:
        file.write(f"# MBPO's recipe against SAC on {args.env}\n\n{meta_markdown(meta)}\n\n")
        task = recipe_settings(args)
        starts = task.pop("learning_starts")
        described = describe(task) or "no task config of MBPO's"
        rule = "the return given by --threshold" if args.threshold is not None else "within 5% of SAC's mean best"
        file.write(
            f"{args.samples} real steps per run (SAC: {budget(args, 'sac')}), {starts} random steps first (both), "
            "SAC's networks "
            f"{args.net_arch or 'SB3 default'} (both; SAC otherwise SB3's defaults), the greedy policy "
            f"evaluated every {args.eval_every} steps on {args.eval_episodes} episodes. MBPO: {described}, the "
            f"recipe's other defaults. 'SAC's threshold': {rule} "
            f"({threshold:.1f}); 'steps / SAC's': the median real steps to it over SAC's (medians over all seeds, a "
            "seed that never reached it counted as beyond its budget). "
            f"Wall time: {args.jobs} runs shared the 2 cores.\n\n"
        )
        file.write(markdown_table(header, table) + "\n")
        if args.note:
            file.write(f"\n{args.note}\n")
    print(markdown_table(header, table))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="InvertedPendulum-v5")
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--samples", type=int, default=6000)
    parser.add_argument(
        "--learning-starts", type=int, default=None, help="random steps first, both runs [default: MBPO's for the task]"
    )
    parser.add_argument("--rollout-length", type=int, default=None, help="[default: MBPO's for the task]")
    parser.add_argument("--updates", type=int, default=None, help="MBPO's updates per env step [default: MBPO's for the task]")
    parser.add_argument(
        "--net-arch", type=int, nargs="*", default=[64, 64], help="SAC's hidden layers, both runs [SB3 and MBPO: 256 256]"
    )
    parser.add_argument("--baseline-samples", type=int, default=None, help="SAC's real steps [default: --samples]")
    parser.add_argument("--threshold", type=float, default=None, help="the return both rows must reach [SAC's best - 5%%]")
    parser.add_argument("--eval-every", type=int, default=500)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--jobs", type=int, default=2)
    add_runner_arguments(parser)
    parser.add_argument("--tag", default="mbpo")
    parser.add_argument("--out", default=RESULTS_DIR)
    parser.add_argument("--aggregate-only", action="store_true")
    parser.add_argument("--note", default="")
    args = parser.parse_args()
    run_dir = os.path.join(args.out, f"{args.tag}_runs")
    os.makedirs(run_dir, exist_ok=True)
    if not args.aggregate_only:
        jobs = [(args.env, variant, seed) for variant in sorted(args.variants, reverse=True) for seed in args.seeds]
        paths = [run_path(run_dir, *job) for job in jobs]
        run_grid("mbpo", "run_one", [(*job, args) for job in jobs], paths, args.jobs, args.ray_address)
    aggregate(args, run_dir)


if __name__ == "__main__":
    main()
