"""
MPC-x: NAF with a fraction x of MPC episodes (iLQG on the true model) in its replay data, the paper's appendix 1.5
(Figure 3, Table 2 columns "-", "0.5", "1"), at an equal budget of real env samples.

Every run charges all real env samples to the budget: NAF's own steps and the MPC steps (``mpc/total_timesteps`` of
:class:`~sb3_naf.callbacks.MPCEpisodeCallback`). NAF's greedy policy mu is evaluated (deterministic, on a separate
env) every ``--eval-every`` samples. x = 0 is plain NAF; x = 0.5 injects one MPC episode per NAF episode; x = 1 (MPC-1)
collects every episode with MPC and NAF learns from them off-policy. NAF settings: ``zoo_configs/naf.yml``.

Runs execute in ``--jobs`` worker processes (one torch thread each); one CSV per run under
``results/<tag>_runs/``; ``--aggregate-only`` rebuilds the table and plot from them.

    python benchmarks/mpc_mixing.py --samples 30000 --jobs 2
"""

import argparse
import csv
import os
import sys
import time
from typing import Any

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import RESULTS_DIR, budget_evaluation, markdown_table, meta_markdown, metadata, write_json
from learning import build_experiment, evaluate, make_eval_env
from runner import add_arguments as add_runner_arguments
from runner import run_grid

FIELDS = ["samples", "agent_timesteps", "mpc_timesteps", "mpc_episodes", "eval_mean", "eval_std", "mpc_ep_rew_mean", "wall_s"]


def run_path(run_dir: str, env_id: str, fraction: float, noise: float, seed: int) -> str:
    noise_tag = f"_c{noise:g}" if noise > 0 else ""
    return os.path.join(run_dir, f"{env_id.replace('/', '_')}_mpc{fraction:g}{noise_tag}_seed{seed}.csv")


def label(fraction: float, noise: float) -> str:
    if fraction == 0:
        return "NAF"
    return f"NAF MPC-{fraction:g}" + (f", c = {noise:g}" if noise > 0 else "")


def configs(args: argparse.Namespace) -> list[tuple[float, float]]:
    """(x, c) pairs: plain NAF once, every x > 0 with every MPC noise scale c."""
    pairs = [(x, c) for x in args.fractions if x > 0 for c in args.mpc_noise]
    return ([(0.0, 0.0)] if 0.0 in args.fractions else []) + pairs


def run_one(env_id: str, fraction: float, noise: float, seed: int, args: argparse.Namespace, path: str) -> str:
    """
    One NAF run with MPC-``fraction`` (Eq. (2) noise scale ``noise`` in the MPC episodes), evaluated every
    ``args.eval_every`` real samples; rows written to ``path``.
    """
    import torch as th

    from sb3_naf.callbacks import MPCEpisodeCallback, default_mpc_factory

    th.set_num_threads(1)
    alphas = 10 ** np.linspace(0, -3, args.alphas)
    experiment = build_experiment("naf", env_id, seed)
    model = experiment.model
    mpc = None
    if fraction > 0:
        # The same controller as benchmarks/mpc.py (forward differences, line search over --alphas step sizes).
        factory = default_mpc_factory(
            horizon=args.horizon,
            iterations=args.iterations,
            noise_scale=noise,
            seed=seed + 30_000,
            ilqg_kwargs={"alphas": alphas},
            fd_method="forward",
        )
        mpc = MPCEpisodeCallback(fraction, factory, seed=seed + 10_000)
    eval_env = make_eval_env(experiment, seed + 20_000)
    rows: list[dict[str, Any]] = []
    start = time.perf_counter()

    def record(model: Any, n_samples: int) -> None:
        mean, std = evaluate(model, eval_env, args.eval_episodes)
        mpc_mean = float(np.mean(mpc.mpc_returns)) if mpc is not None and mpc.mpc_returns else float("nan")
        rows.append(
            {
                "samples": n_samples,
                "agent_timesteps": model.num_timesteps - (mpc.n_mpc_timesteps if mpc and mpc.mpc_only else 0),
                "mpc_timesteps": mpc.n_mpc_timesteps if mpc else 0,
                "mpc_episodes": mpc.n_mpc_episodes if mpc else 0,
                "eval_mean": float(mean),
                "eval_std": float(std),
                "mpc_ep_rew_mean": mpc_mean,
                "wall_s": time.perf_counter() - start,
            }
        )
        print(f"{env_id} {label(fraction, noise)} seed {seed}: {rows[-1]}", flush=True)

    def real_samples(model: Any) -> int:
        return mpc.total_timesteps if mpc is not None else model.num_timesteps

    budget = budget_evaluation(real_samples, args.samples, args.eval_every, record)  # after MPC: it checks at rollout ends
    callbacks = [*experiment.callbacks, *([mpc] if mpc is not None else []), budget]
    model.learn(args.samples, callback=callbacks)
    if mpc is not None and mpc.controller is not None:
        failures = sum(getattr(c, "n_failures", 0) for c in (mpc.controllers or [mpc.controller]))
        print(f"{env_id} {label(fraction, noise)} seed {seed}: {failures} failed backward passes", flush=True)
    with open(path, "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=FIELDS)
        writer.writeheader()
        writer.writerows(rows)
    return path


def load_runs(run_dir: str, env_id: str, pairs: list[tuple[float, float]], seeds: list[int]) -> dict:
    """:return: (x, c) -> one list of evaluation rows per seed found"""
    runs: dict[tuple[float, float], list[list[dict]]] = {}
    for fraction, noise in pairs:
        for seed in seeds:
            path = run_path(run_dir, env_id, fraction, noise, seed)
            if os.path.exists(path):
                with open(path) as file:
                    rows = [{k: float(v) for k, v in row.items()} for row in csv.DictReader(file)]
                if rows:
                    runs.setdefault((fraction, noise), []).append(rows)
    return runs


def samples_to(rows: list[dict], threshold: float) -> float:
    """The first evaluation's sample count with a return >= threshold (nan if never)."""
    for row in rows:
        if row["eval_mean"] >= threshold:
            return row["samples"]
    return float("nan")


def aggregate(args: argparse.Namespace, run_dir: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = load_runs(run_dir, args.env, configs(args), args.seeds)
    base = runs.get((0.0, 0.0))
    base_final = float(np.mean([r[-1]["eval_mean"] for r in base])) if base else float("nan")
    rows, records = [], []
    fig, (ax, zoom) = plt.subplots(1, 2, figsize=(12, 4.5))
    for (fraction, noise), seed_runs in sorted(runs.items()):
        n = min(len(r) for r in seed_runs)
        samples = np.array([row["samples"] for row in seed_runs[0][:n]])
        curves = np.array([[row["eval_mean"] for row in r[:n]] for r in seed_runs])
        finals = curves[:, -1]
        bests = curves.max(axis=1)
        reach = [samples_to(r, args.threshold) for r in seed_runs]
        mpc_returns = [r[-1]["mpc_ep_rew_mean"] for r in seed_runs]
        mpc_steps = [r[-1]["mpc_timesteps"] for r in seed_runs]
        walls = [r[-1]["wall_s"] for r in seed_runs]
        record = {
            "mpc_fraction": fraction,
            "mpc_noise_scale": noise,
            "seeds": len(seed_runs),
            "samples": int(samples[-1]),
            "final_mean": float(finals.mean()),
            "final_std": float(finals.std()),
            "best_mean": float(bests.mean()),
            "best_std": float(bests.std()),
            "samples_to_threshold": reach,
            "mpc_timesteps_mean": float(np.mean(mpc_steps)),
            "mpc_ep_rew_mean": float(np.nanmean(mpc_returns)) if fraction > 0 else None,
            "wall_s_mean": float(np.mean(walls)),
        }
        records.append(record)
        reached = [x for x in reach if np.isfinite(x)]
        rows.append(
            [
                label(fraction, noise),
                len(seed_runs),
                int(samples[-1]),
                f"{int(np.mean(mpc_steps))}",
                f"{finals.mean():.2f} ± {finals.std():.2f}",
                f"{bests.mean():.2f} ± {bests.std():.2f}",
                f"{finals.mean() / base_final:.2f}" if base and fraction > 0 else "",
                f"{len(reached)}/{len(reach)}" + (f", median {int(np.median(reached))}" if reached else ""),
                f"{np.nanmean(mpc_returns):.2f}" if fraction > 0 else "",
                f"{np.mean(walls):.0f}",
            ]
        )
        mean, std = curves.mean(axis=0), curves.std(axis=0)
        for axis in (ax, zoom):
            axis.plot(samples, mean, label=label(fraction, noise))
            axis.fill_between(samples, mean - std, mean + std, alpha=0.2)
    for axis in (ax, zoom):
        axis.axhline(args.threshold, color="grey", lw=0.8, ls="--")
        axis.set_xlabel("real env samples (NAF + MPC)")
        axis.set_ylabel(f"return of mu ({args.eval_episodes} episodes), mean ± std over seeds")
    ax.set_title(f"{args.env}: MPC-x at an equal sample budget")
    zoom.set_title(f"the same, returns near the threshold {args.threshold:g}")
    zoom.set_ylim(2 * args.threshold, 0.5 * args.threshold)
    ax.legend()
    fig.tight_layout()
    out = os.path.join(args.out, args.tag)
    fig.savefig(out + ".png", dpi=110)
    header = [
        "run",
        "seeds",
        "samples",
        "of which MPC",
        "final return",
        "best return",
        "final / NAF's",
        f"reached {args.threshold:g} (samples)",
        "MPC episode return",
        "wall s",
    ]
    meta = metadata()
    meta["machine"]["workers"] = args.jobs
    settings = {k: v for k, v in vars(args).items() if k not in ("aggregate_only",)}
    write_json(out + ".json", {"meta": meta, "settings": settings, "results": records})
    with open(out + ".csv", "w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(header)
        writer.writerows(rows)
    with open(out + ".md", "w") as file:
        file.write(f"# MPC-x on {args.env}\n\n{meta_markdown(meta)}\n\n")
        file.write(
            f"NAF (zoo_configs/naf.yml) with a fraction x of MPC episodes (iLQG, H = {args.horizon}, {args.iterations} "
            f"iteration(s) per step, true model), {args.samples} real env samples per run (NAF's and MPC's together). "
            f"mu evaluated deterministically every {args.eval_every} samples over {args.eval_episodes} episodes; mean ± "
            "std over seeds of the last evaluation (final) and of each seed's best. c: the MPC episodes' Eq. (2) noise "
            "scale, actions ~ N(u, -c Q_uu^-1) (none: deterministic MPC). 'final / NAF's' is the ratio of "
            "final returns to plain NAF's of the same run (returns are negative: below 1 is better).\n\n"
        )
        table = markdown_table(header, rows)
        file.write(table + "\n")
        if args.note:
            file.write(f"\n{args.note}\n")
    print(table)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="Reacher-v5")
    parser.add_argument("--fractions", type=float, nargs="+", default=[0.0, 0.5, 1.0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--samples", type=int, default=20_000, help="real env samples per run (NAF's + MPC's)")
    parser.add_argument("--eval-every", type=int, default=2000)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--threshold", type=float, default=-6.0, help="return for the 'samples to reach' column")
    parser.add_argument(
        "--mpc-noise", type=float, nargs="+", default=[0.0], help="Eq. (2) noise scales c of the MPC episodes (0: none)"
    )
    parser.add_argument("--horizon", type=int, default=20)
    parser.add_argument("--iterations", type=int, default=1)
    parser.add_argument("--alphas", type=int, default=5, help="line-search step sizes, 10^linspace(0, -3, n)")
    parser.add_argument("--jobs", type=int, default=2, help="parallel worker processes")
    add_runner_arguments(parser)
    parser.add_argument("--tag", default="mpc_mixing")
    parser.add_argument("--out", default=RESULTS_DIR)
    parser.add_argument("--aggregate-only", action="store_true")
    parser.add_argument("--note", default="", help="text added under the table (e.g. the commands of the runs)")
    args = parser.parse_args()
    import torch as th

    th.set_num_threads(1)  # the workers' setting, also recorded in the metadata
    run_dir = os.path.join(args.out, f"{args.tag}_runs")
    os.makedirs(run_dir, exist_ok=True)
    if not args.aggregate_only:
        jobs = [(args.env, x, c, seed) for x, c in configs(args) for seed in args.seeds]
        jobs.sort(key=lambda job: -job[1])  # the slowest (MPC-1) first
        paths = [run_path(run_dir, *job) for job in jobs]
        run_grid("mpc_mixing", "run_one", [(*job, args) for job in jobs], paths, args.jobs, args.ray_address)
    aggregate(args, run_dir)


if __name__ == "__main__":
    main()
