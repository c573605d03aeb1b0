"""
Learning curves of NAF vs SB3's DDPG, TD3 and SAC with equal env-step budgets.

Hyperparameters come from ``zoo_configs/<algo>.yml`` (rl-zoo format), parsed by rl-zoo3 itself
(:func:`sb3_naf.zoo.build_experiment`: ``normalize``, ``n_envs``, wrappers, ``callback``, schedules all apply): NAF's
published settings and, for the baselines, SB3's defaults with Gaussian noise 0.1 (SAC: its own entropy-driven
exploration). Every run is
evaluated every ``--eval-freq`` env steps with deterministic actions on a separate, seeded env. A run
"diverges" if training raises (e.g. a non-finite loss) or its parameters become non-finite.

Runs execute in ``--jobs`` worker processes (one torch thread each) and write one CSV per run under
``<out>/learning_runs/``, so an interrupted benchmark resumes where it stopped. The aggregate goes to
``learning.csv``, ``learning.json``, ``learning.png`` and ``learning.md`` (``--tag`` changes the prefix).

    python benchmarks/learning.py                               # Pendulum-v1 + Reacher-v5, 3 seeds, 4 algos
    python benchmarks/learning.py --envs Pendulum-v1 --seeds 0 --timesteps 3000 --out /tmp/bench   # smoke run
"""

import argparse
import csv
import math
import os
import sys
import time
from typing import Any

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import RESULTS_DIR, markdown_table, meta_markdown, metadata, write_json
from runner import add_arguments as add_runner_arguments
from runner import run_grid

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIG_DIRS = (os.path.join(ROOT, "zoo_configs"), os.path.join(ROOT, "benchmarks", "configs"))
ALGO_ORDER = ("naf", "naf_shared", "ddpg", "td3", "sac")
DEFAULT_STEPS = {"Pendulum-v1": 10_000, "Reacher-v5": 30_000}
FIELDS = ["env", "algo", "seed", "timesteps", "mean_return", "std_return", "wall_seconds", "diverged"]


def config_path(algo: str) -> str:
    """
    The hyperparameter file of ``algo``: ``zoo_configs/<algo>.yml`` (rl-zoo format), or for benchmark-only variants
    such as ``naf_shared`` (the algorithm before the first ``_`` with other hyperparameters)
    ``benchmarks/configs/<algo>.yml``.
    """
    paths = [os.path.join(folder, f"{algo}.yml") for folder in CONFIG_DIRS]
    path = next((p for p in paths if os.path.exists(p)), None)
    if path is None:
        raise FileNotFoundError(f"no hyperparameter file for {algo}: looked for {paths}")
    return path


def file_entry(algo: str, env_id: str) -> dict[str, Any]:
    """``algo``'s entry for ``env_id`` as its file writes it, and the file (relative to the repository), for results."""
    import yaml

    path = config_path(algo)
    with open(path) as file:
        entry = (yaml.safe_load(file) or {}).get(env_id)
    if entry is None:
        raise KeyError(f"{path} has no entry for {env_id}")
    return {"file": os.path.relpath(path, ROOT), **entry}


def build_experiment(algo: str, env_id: str, seed: int, **overrides: Any) -> Any:
    """
    The model of ``algo`` on ``env_id`` built by rl-zoo3's own parsing of its file (:func:`sb3_naf.zoo.build_experiment`:
    ``normalize``, ``n_envs``, ``env_wrapper``, ``frame_stack``, ``callback``, schedules, noise), so a benchmark trains
    what ``python -m sb3_naf.train --algo <algo> --env <env_id> --seed <seed> -conf <file>`` trains. ``overrides``
    replace or add constructor arguments (e.g. an imagination buffer).

    :return: a :class:`sb3_naf.zoo.ZooExperiment` (``.model``, ``.callbacks`` for ``learn``, ``.n_timesteps``,
        ``.make_eval_env(seed)``)
    """
    from sb3_naf.zoo import build_experiment as zoo_build_experiment

    return zoo_build_experiment(algo.split("_")[0], env_id, seed, config=config_path(algo), overrides=overrides)


def make_eval_env(experiment: Any, seed: int) -> Any:
    """
    The experiment's evaluation env (rl-zoo3's: the training env's wrappers, frozen normalisation), reset once with
    ``seed``; the episodes :func:`evaluate` then runs follow that reset, as after ``Monitor(gym.make(env_id)).reset(seed)``.
    """
    env = experiment.make_eval_env(seed)
    env.reset()
    return env


def evaluate(model: Any, eval_env: Any, n_episodes: int) -> tuple[float, float]:
    """Mean and std of ``n_episodes`` deterministic episodes, the normalisation statistics synced first (rl-zoo3's)."""
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.vec_env import sync_envs_normalization

    if model.get_env() is not None:
        sync_envs_normalization(model.get_env(), eval_env)
    mean, std = evaluate_policy(model, eval_env, n_eval_episodes=n_episodes, deterministic=True)
    return float(mean), float(std)


def run_path(run_dir: str, env_id: str, algo: str, seed: int) -> str:
    """One run's CSV; namespaced env ids (``sb3_naf/Canada2d-v0``) get ``_`` for ``/``."""
    return os.path.join(run_dir, f"{env_id.replace('/', '_')}_{algo}_seed{seed}.csv")


def run_at(env_id: str, algo: str, seed: int, timesteps: int, eval_freq: int, eval_episodes: int, path: str) -> str:
    """:func:`run_one` writing to ``path`` (its folder the run folder): the form ``runner.run_grid`` calls."""
    written = run_one(env_id, algo, seed, timesteps, eval_freq, eval_episodes, os.path.dirname(path))
    if os.path.abspath(written) != os.path.abspath(path):
        raise ValueError(f"run_one wrote {written}, not {path}")
    return path


def run_one(env_id: str, algo: str, seed: int, timesteps: int, eval_freq: int, eval_episodes: int, run_dir: str) -> str:
    """Train one (env, algo, seed) and write its evaluation curve; returns the CSV path."""
    import torch as th

    th.set_num_threads(1)
    path = run_path(run_dir, env_id, algo, seed)
    if os.path.exists(path):
        with open(path) as file:
            rows = list(csv.DictReader(file))
        if rows and (int(rows[-1]["timesteps"]) >= timesteps or rows[-1]["diverged"] == "True"):
            return path  # finished earlier: resume skips it
    experiment = build_experiment(algo, env_id, seed)
    model = experiment.model
    eval_env = make_eval_env(experiment, 10_000 + seed)
    rows = []
    start = time.time()
    diverged = False
    done_steps = 0
    while done_steps < timesteps and not diverged:
        chunk = min(eval_freq, timesteps - done_steps)
        try:
            model.learn(chunk, callback=experiment.callbacks, reset_num_timesteps=False)
        except (FloatingPointError, ValueError, RuntimeError) as error:  # NAF raises NonFiniteLossError
            print(f"{env_id} {algo} seed {seed}: training stopped: {error}", flush=True)
            diverged = True
        done_steps = model.num_timesteps
        if not all(bool(th.isfinite(p).all()) for p in model.policy.parameters()):
            diverged = True
        if diverged:
            mean, std = math.nan, math.nan
        else:
            mean, std = evaluate(model, eval_env, eval_episodes)
        rows.append([env_id, algo, seed, done_steps, mean, std, round(time.time() - start, 1), diverged])
        print(f"{env_id} {algo} seed {seed} step {done_steps}: {mean:.3f} +/- {std:.3f}", flush=True)
    os.makedirs(run_dir, exist_ok=True)
    with open(path, "w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(FIELDS)
        writer.writerows(rows)
    return path


def ordered_algos(rows: list[dict[str, Any]]) -> list[str]:
    """Algorithms of ``rows``: the usual ones first, in ALGO_ORDER, then variants in order of appearance."""
    seen = list(dict.fromkeys(r["algo"] for r in rows))
    return [a for a in ALGO_ORDER if a in seen] + [a for a in seen if a not in ALGO_ORDER]


def aggregate(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (env, algo): final and best evaluation return, mean and std over seeds."""
    summary = []
    for env_id in sorted({r["env"] for r in rows}):
        for algo in [a for a in ordered_algos(rows) if any(r["algo"] == a and r["env"] == env_id for r in rows)]:
            runs = [r for r in rows if r["env"] == env_id and r["algo"] == algo]
            seeds = sorted({r["seed"] for r in runs})
            finals, bests, speeds, diverged = [], [], [], 0
            for seed in seeds:
                curve = sorted((r for r in runs if r["seed"] == seed), key=lambda r: r["timesteps"])
                returns = [r["mean_return"] for r in curve]
                finals.append(returns[-1])
                bests.append(np.nanmax(returns) if not all(math.isnan(x) for x in returns) else math.nan)
                speeds.append(curve[-1]["timesteps"] / max(curve[-1]["wall_seconds"], 1e-9))
                diverged += int(any(r["diverged"] for r in curve))
            summary.append(
                {
                    "env": env_id,
                    "algo": algo,
                    "seeds": len(seeds),
                    "timesteps": max(r["timesteps"] for r in runs),
                    "final_mean": float(np.mean(finals)),
                    "final_std": float(np.std(finals)),
                    "best_mean": float(np.mean(bests)),
                    "best_std": float(np.std(bests)),
                    "steps_per_second": float(np.mean(speeds)),
                    "diverged_seeds": diverged,
                }
            )
    return summary


def plot(rows: list[dict[str, Any]], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    envs = sorted({r["env"] for r in rows})
    if not envs:
        return
    fig, axes = plt.subplots(1, len(envs), figsize=(5 * len(envs), 3.6), squeeze=False)
    for ax, env_id in zip(axes[0], envs, strict=True):
        for algo in ordered_algos(rows):
            runs = [r for r in rows if r["env"] == env_id and r["algo"] == algo]
            if not runs:
                continue
            steps = sorted({r["timesteps"] for r in runs})
            curves = np.array(
                [
                    [
                        np.nanmean([r["mean_return"] for r in runs if r["timesteps"] == t and r["seed"] == s] or [np.nan])
                        for t in steps
                    ]
                    for s in sorted({r["seed"] for r in runs})
                ]
            )
            mean, std = np.nanmean(curves, axis=0), np.nanstd(curves, axis=0)
            ax.plot(steps, mean, label=algo.upper().replace("_", " "))
            ax.fill_between(steps, mean - std, mean + std, alpha=0.2)
        ax.set_title(env_id)
        ax.set_xlabel("env steps")
        ax.set_ylabel("evaluation return (mean ± std over seeds)")
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main(argv: list[str] | None = None, description: str = __doc__ or "", tag: str = "learning") -> None:
    parser = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=["Pendulum-v1", "Reacher-v5"])
    parser.add_argument("--algos", nargs="+", default=["naf", "ddpg", "td3", "sac"])
    parser.add_argument("--reference", default="ddpg", help="the algo the 'final >=' column compares to")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--timesteps", type=int, default=None, help="override the per-env budget (same for every algo)")
    parser.add_argument("--eval-freq", type=int, default=2000)
    parser.add_argument("--eval-episodes", type=int, default=20)
    parser.add_argument("--jobs", type=int, default=2, help="parallel worker processes")
    add_runner_arguments(parser)
    parser.add_argument("--out", default=RESULTS_DIR)
    parser.add_argument("--aggregate-only", action="store_true", help="only tabulate the runs already in <out>/<tag>_runs")
    parser.add_argument("--tag", default=tag, help="prefix of the result files (<tag>.csv, <tag>_runs/, ...)")
    args = parser.parse_args(argv)

    run_dir = os.path.join(args.out, f"{args.tag}_runs")
    os.makedirs(run_dir, exist_ok=True)
    jobs = [
        (env_id, algo, seed, args.timesteps or DEFAULT_STEPS.get(env_id, 30_000), args.eval_freq, args.eval_episodes, run_dir)
        for env_id in args.envs
        for seed in args.seeds
        for algo in args.algos
    ]
    if args.aggregate_only:
        # Tables and plots from the runs already written; the missing ones are listed, not run.
        paths = [run_path(run_dir, env_id, algo, seed) for env_id, algo, seed, *_ in jobs]
        missing = [p for p in paths if not os.path.exists(p)]
        if missing:
            print("not run (yet):", ", ".join(os.path.basename(p) for p in missing))
        paths = [p for p in paths if os.path.exists(p)]
    else:
        # Longest runs first, so the two workers finish together.
        jobs.sort(key=lambda job: -job[3])
        paths = [run_path(run_dir, env_id, algo, seed) for env_id, algo, seed, *_ in jobs]
        run_grid("learning", "run_at", [job[:-1] for job in jobs], paths, workers=args.jobs, ray_address=args.ray_address)

    rows: list[dict[str, Any]] = []
    for path in paths:
        with open(path) as file:
            for row in csv.DictReader(file):
                rows.append(
                    {
                        "env": row["env"],
                        "algo": row["algo"],
                        "seed": int(row["seed"]),
                        "timesteps": int(row["timesteps"]),
                        "mean_return": float(row["mean_return"]),
                        "std_return": float(row["std_return"]),
                        "wall_seconds": float(row["wall_seconds"]),
                        "diverged": row["diverged"] == "True",
                    }
                )
    summary = aggregate(rows)
    import torch as th

    th.set_num_threads(1)  # as in every worker: the metadata reports one torch thread per run
    meta = metadata("cpu")
    meta["machine"]["workers"] = args.jobs
    configs = {algo: {env_id: file_entry(algo, env_id) for env_id in args.envs} for algo in args.algos}
    write_json(
        os.path.join(args.out, f"{args.tag}.json"),
        {"meta": meta, "settings": vars(args), "configs": configs, "summary": summary},
    )
    with open(os.path.join(args.out, f"{args.tag}.csv"), "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=FIELDS)
        writer.writeheader()
        writer.writerows(rows)

    def compare(s: dict[str, Any], ref: dict[str, Any] | None) -> str:
        if ref is None or s["algo"] == args.reference:
            return ""
        return "yes" if s["final_mean"] >= ref["final_mean"] else "no"

    reference = args.reference.upper().replace("_", " ")
    table_rows = []
    for s in summary:
        ref = next((d for d in summary if d["env"] == s["env"] and d["algo"] == args.reference), None)
        table_rows.append(
            [
                s["env"],
                s["algo"].upper(),
                s["seeds"],
                s["timesteps"],
                f"{s['final_mean']:.2f} ± {s['final_std']:.2f}",
                f"{s['best_mean']:.2f} ± {s['best_std']:.2f}",
                compare(s, ref),
                f"{s['steps_per_second']:.0f}",
                s["diverged_seeds"],
            ]
        )
    header = [
        "env",
        "algo",
        "seeds",
        "env steps",
        "final return",
        "best return",
        f"final ≥ {reference}",
        "steps/s",
        "diverged",
    ]
    markdown = "\n".join(
        [
            f"# {args.tag}: " + ", ".join(a.upper().replace("_", " ") for a in ordered_algos(rows)),
            "",
            meta_markdown(meta),
            "",
            f"Deterministic evaluation every {args.eval_freq} steps, {args.eval_episodes} episodes; mean ± std over seeds "
            "of the last evaluation (final) and of each seed's best evaluation (best). "
            "Hyperparameters: `zoo_configs/`, `benchmarks/configs/`.",
            "",
            markdown_table(header, table_rows),
            "",
        ]
    )
    with open(os.path.join(args.out, f"{args.tag}.md"), "w") as file:
        file.write(markdown)
    print(markdown)
    try:
        plot(rows, os.path.join(args.out, f"{args.tag}.png"))
    except ImportError:
        print("matplotlib not installed: no plot (pip install -e '.[plots]')")


if __name__ == "__main__":
    main()
