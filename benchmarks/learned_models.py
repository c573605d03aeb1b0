"""
Algorithm 2 with learned local models, the paper's Table 2 form on its fixed-start tasks: NAF, NAF + ImR (TVLG),
NAF + iLQG-0.5 (TVLG), NAF + ImR + iLQG-0.5 (TVLG), NAF + ImR (ensemble) and NAF + ImR (true model) as the best case,
and ImR (TVLG) with shorter rollouts (l = 3, l = 1: the ``_l<N>`` variants), at equal budgets of real env samples
(the iLQG episodes' steps counted). The runs are benchmarks/acceleration.py's (same code, same per-run CSVs,
resumable); this script runs them for several envs, aggregates each env's table and plot
(``learned_models_<env>.{md,csv,json,png}``), and writes ``learned_models.md`` with all tables, the target check
(ImR with TVLG recovers at least half of the true-model speed-up over plain NAF) and a timing table: one TVLG fit +
one KL-iLQG step (T = the env's horizon) against one true-model iLQG iteration (MujocoModel, the same T), one thread.

    python benchmarks/learned_models.py --jobs 2
    python benchmarks/learned_models.py --envs sb3_naf/Peg-v0 --samples 3000 --seeds 0 --variants naf naf_imr_tvlg \
        --tag smoke --out /tmp/bench
"""

import argparse
import json
import os
import sys
import time
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy (see acceleration.py)

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import acceleration
from common import RESULTS_DIR, markdown_table, meta_markdown, metadata, write_json
from runner import add_arguments as add_runner_arguments
from runner import run_grid

ENVS = ("sb3_naf/Peg-v0", "sb3_naf/CartpoleSwingup-v0", "sb3_naf/Reacher3FixedTarget-v0")
# ImR rows with the target rate spread over each real step's updates (``_tau``: the stable form on Reacher-v5,
# benchmarks/results/acceleration.md)
VARIANTS = (
    "naf",
    "naf_imr_tvlg_tau",
    "naf_ilqg0.5",
    "naf_imr_tvlg_ilqg0.5_tau",
    "naf_imr_ensemble_tau",
    "naf_imr_tau",
    # ImR from TVLG with shorter rollouts (less compounding of the linearisation error): l = 3 and l = 1
    "naf_imr_tvlg_tau_l3",
    "naf_imr_tvlg_tau_l1",
)


def env_tag(tag: str, env_id: str) -> str:
    return f"{tag}_{env_id.split('/')[-1].split('-')[0]}"


def fit_and_step_timing(env_id: str, episodes: int, repeats: int) -> dict[str, Any]:
    """
    Seconds of one TVLG fit on ``episodes`` random-action episodes plus one KL-iLQG step from the behaviour's
    linear-Gaussian fit, against one true-model iLQG iteration (``ILQG.solve(max_iterations=1)`` on MujocoModel from a
    reset state, forward differences), both over the env's full horizon, one thread; medians of ``repeats``.
    """
    import gymnasium as gym
    import torch as th

    from sb3_naf.control import ILQG, KLConstrainedILQG, fit_linear_gaussian_controller
    from sb3_naf.dynamics import MujocoModel, TVLGModel

    th.set_num_threads(1)
    env = gym.make(env_id)
    horizon = int(env.spec.max_episode_steps)  # type: ignore[union-attr]
    rng = np.random.default_rng(0)
    low, high = env.action_space.low, env.action_space.high  # type: ignore[attr-defined]
    obs_dim, act_dim = int(np.prod(env.observation_space.shape)), int(np.prod(env.action_space.shape))
    observations = np.zeros((episodes, horizon + 1, obs_dim))
    actions = rng.uniform(low, high, size=(episodes, horizon, act_dim))
    rewards = np.zeros((episodes, horizon))
    for i in range(episodes):
        observations[i, 0] = env.reset(seed=i)[0].reshape(-1)
        for t in range(horizon):
            obs, reward, _, _, _ = env.step(actions[i, t].astype(np.float32))
            observations[i, t + 1], rewards[i, t] = np.asarray(obs).reshape(-1), reward
    tvlg_s, kl_s = [], []
    model = TVLGModel.from_env(env)
    steps = np.arange(horizon)

    def expansion(x: np.ndarray, u: np.ndarray) -> Any:
        return model.reward_expansion(model.states_from_observations(x, steps), u)

    previous = fit_linear_gaussian_controller(observations, actions, action_low=low, action_high=high)
    for _ in range(repeats):
        start = time.perf_counter()
        model.fit(observations, actions, rewards)
        tvlg_s.append(time.perf_counter() - start)
        kl = KLConstrainedILQG(epsilon=1.0)
        start = time.perf_counter()
        kl.step(model.F, model.f, model.covariance, expansion, previous, model.x0_mean, model.x0_covariance)
        kl_s.append(time.perf_counter() - start)
    true_model = MujocoModel(env, fd_method="forward")
    env.reset(seed=0)
    x0 = true_model.get_state(env)
    ilqg = ILQG(true_model, horizon, max_iterations=1)
    u0 = np.tile(0.5 * (low + high), (horizon, 1))
    ilqg_s = []
    for _ in range(repeats):
        start = time.perf_counter()
        ilqg.solve(x0, u0, max_iterations=1, compute_gains=False)
        ilqg_s.append(time.perf_counter() - start)
    fit, step, true_iteration = float(np.median(tvlg_s)), float(np.median(kl_s)), float(np.median(ilqg_s))
    return {
        "env": env_id,
        "horizon": horizon,
        "episodes": episodes,
        "tvlg_fit_s": fit,
        "kl_step_s": step,
        "true_ilqg_iteration_s": true_iteration,
        "ratio": (fit + step) / true_iteration,
    }


def median_episodes(record: dict[str, Any] | None) -> float:
    """
    :param record: a variant's aggregate record (``episodes_to_naf_threshold``: per seed, nan when not reached)
    :return: the median over all seeds of the episodes to plain NAF's threshold, a seed that did not reach it counted
        as beyond the budget (inf): finite when more than half the seeds reached it
    """
    if not record or not record.get("episodes_to_naf_threshold"):
        return float("nan")
    episodes = np.asarray(record["episodes_to_naf_threshold"], dtype=float)
    return float(np.median(np.where(np.isfinite(episodes), episodes, np.inf)))


def speed_up(record_by_variant: dict[str, dict[str, Any]], variant: str) -> float:
    """
    Plain NAF's median episodes to its threshold over ``variant``'s, both medians over all seeds with a seed short of
    the threshold counted as beyond the budget (:func:`median_episodes`); nan when either median is beyond it.
    """
    naf, other = median_episodes(record_by_variant.get("naf")), median_episodes(record_by_variant.get(variant))
    return naf / other if np.isfinite(naf) and np.isfinite(other) and other > 0 else float("nan")


def tvlg_rows(variants: list[str], default_length: int = 10) -> list[str]:
    """
    :param default_length: the rollout length of the rows without an ``_l<N>`` suffix (--rollout-length)
    :return: the learned-local-model rows of the summary: iLQG-x from TVLG without imagination first, then ImR from
        TVLG (with or without iLQG-x; the ``_tau`` forms where run), shortest rollouts first
    """
    ilqg_only = sorted(v for v in variants if "_ilqg" in v and "_imr" not in v)
    rows = [v for v in variants if v.startswith("naf_imr_tvlg")]
    tau_rows = [v for v in rows if "tau" in v.split("_")]
    return ilqg_only + sorted(
        tau_rows or rows,
        key=lambda v: (
            "_ilqg" in v,
            acceleration.rollout_length(v, default_length),
            acceleration.imagination_stop(v) is not None,
            v,
        ),
    )


#: the summary's columns: one line per (env, learned-model row)
SUMMARY_HEADER = [
    "env",
    "row",
    "NAF: median episodes",
    "row: median episodes",
    "speed-up",
    "ImR (true): speed-up",
    "episodes / plain NAF's: bound, (1 + true's) / 2",
    "recovered, (1 - row's) / (1 - true's)",
    "half the true model's saving (row's episodes / NAF's <= bound)",
]


def summary_line(
    env_id: str, records: dict[str, dict[str, Any]], variant: str, true_row: str, budget_episodes: float
) -> list[str]:
    """
    :return: the summary line of one learned-model row: the medians, its speed-up over plain NAF, the true model's,
        and the issue's target in episode ratios (row's and true model's episodes over plain NAF's, r and r_true): the
        bound (1 + r_true) / 2, the share of the true model's saving the row recovers, (1 - r) / (1 - r_true), and
        whether r <= the bound (the same as a share >= 0.5; nan where the true model saves nothing). In speed-ups
        s = 1 / r this share is not (s - 1) / (s_true - 1), which asks for r <= 2 r_true / (1 + r_true).
    """
    true_speed_up = speed_up(records, true_row)
    row_speed_up = speed_up(records, variant)
    ratio, true_ratio = 1.0 / row_speed_up, 1.0 / true_speed_up  # nan stays nan
    bound = (1.0 + true_ratio) / 2.0 if true_speed_up > 1.0 else float("nan")
    recovered = (1.0 - ratio) / (1.0 - true_ratio) if true_speed_up > 1.0 else float("nan")
    return [
        env_id,
        acceleration.LABELS.get(variant, variant),
        episodes_cell(median_episodes(records.get("naf")), budget_episodes),
        episodes_cell(median_episodes(records.get(variant)), budget_episodes),
        speed_up_cell(records, variant, row_speed_up, budget_episodes),
        speed_up_cell(records, true_row, true_speed_up, budget_episodes),
        f"{bound:.2f}",
        f"{recovered:.2f}",
        # medians are whole or half episodes: a ratio equal to the bound meets it (1e-9: the division's rounding)
        "met" if ratio <= bound + 1e-9 else "missed",
    ]


def episodes_cell(episodes: float, budget_episodes: float) -> str:
    """:return: the median episodes, ``> budget`` when beyond it"""
    return f"> {budget_episodes:.0f}" if episodes == np.inf else f"{episodes:.0f}"


def speed_up_cell(records: dict[str, dict[str, Any]], variant: str, value: float, budget_episodes: float) -> str:
    """
    :return: the speed-up, or where plain NAF's median seed did not reach its threshold within the budget while the
        row's did, the lower bound ``> budget / row's median``
    """
    if np.isfinite(value):
        return f"{value:.2f}"
    naf, other = median_episodes(records.get("naf")), median_episodes(records.get(variant))
    if naf == np.inf and np.isfinite(other) and other > 0:
        return f"> {budget_episodes / other:.2f}"
    return "nan"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=list(ENVS))
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=acceleration.VARIANTS)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--samples", type=int, default=20_000, help="real samples per run (every variant)")
    parser.add_argument("--rollout-length", type=int, default=10)
    parser.add_argument("--eval-every", type=int, default=1000)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--timing-episodes", type=int, default=10)
    parser.add_argument("--jobs", type=int, default=2)
    add_runner_arguments(parser)
    parser.add_argument("--tag", default="learned_models")
    parser.add_argument("--out", default=RESULTS_DIR)
    parser.add_argument("--aggregate-only", action="store_true")
    parser.add_argument(
        "--reeval-episodes", type=int, default=100, help="acceleration.py's: final and best policy re-evaluated; 0: off"
    )
    parser.add_argument("--no-timing", action="store_true")
    parser.add_argument("--note", default="")
    args = parser.parse_args()
    import gymnasium as gym

    import sb3_naf  # noqa: F401  (registers the sb3_naf/ envs)

    run_dir = os.path.join(args.out, f"{args.tag}_runs")
    os.makedirs(run_dir, exist_ok=True)
    if not args.aggregate_only:
        jobs = [(env_id, variant, seed) for env_id in args.envs for variant in args.variants for seed in args.seeds]
        jobs.sort(key=lambda job: ("imr" not in job[1], "ilqg" not in job[1]))  # the slowest first
        run_args = argparse.Namespace(
            rollout_length=args.rollout_length,
            eval_every=args.eval_every,
            eval_episodes=args.eval_episodes,
            reeval_episodes=args.reeval_episodes,
        )
        paths = [acceleration.run_path(run_dir, env_id, variant, seed) for env_id, variant, seed in jobs]
        grid = [(env_id, variant, seed, args.samples, run_args) for env_id, variant, seed in jobs]
        run_grid("acceleration", "run_one", grid, paths, args.jobs, args.ray_address)
    sections, summary = [], []
    tvlg_variants = tvlg_rows(args.variants, args.rollout_length)
    header = SUMMARY_HEADER
    for env_id in args.envs:
        env_args = argparse.Namespace(
            env=env_id,
            variants=args.variants,
            seeds=args.seeds,
            samples=args.samples,
            baseline_samples=args.samples,
            rollout_length=args.rollout_length,
            threshold=None,
            eval_every=args.eval_every,
            eval_episodes=args.eval_episodes,
            episode_length=gym.spec(env_id).max_episode_steps,
            jobs=args.jobs,
            tag=env_tag(args.tag, env_id),
            out=args.out,
            note="",
        )
        # the per-env tables and plot, from the runs in <tag>_runs (acceleration.aggregate reads <its tag>_runs)
        acceleration.aggregate(env_args, run_dir, [])
        with open(os.path.join(args.out, env_args.tag + ".json")) as file:
            records = {r["variant"]: r for r in json.load(file)["results"]}
        true_row = "naf_imr_tau" if "naf_imr_tau" in args.variants else "naf_imr"
        budget_episodes = args.samples / gym.spec(env_id).max_episode_steps
        summary += [summary_line(env_id, records, row, true_row, budget_episodes) for row in tvlg_variants if row in records]
        with open(os.path.join(args.out, env_args.tag + ".md")) as file:
            table = file.read().split("\n\n")
        sections.append((env_id, env_args.tag, next((part for part in table if part.startswith("| run")), "")))
    timing = [] if args.no_timing else [fit_and_step_timing(env_id, args.timing_episodes, 3) for env_id in args.envs]
    meta = metadata()
    meta["machine"]["workers"] = args.jobs
    write_json(
        os.path.join(args.out, args.tag + ".json"),
        {"meta": meta, "settings": vars(args), "speed_up_header": header, "speed_up": summary, "timing": timing},
    )
    with open(os.path.join(args.out, args.tag + ".md"), "w") as file:
        file.write("# Learned local models (Algorithm 2 without the simulator; the paper's Table 2 form)\n\n")
        file.write(meta_markdown(meta) + "\n\n")
        file.write(
            f"Real samples per run: {args.samples}, every real step counted (the iLQG episodes' included). ImR: "
            f"l = {args.rollout_length}, Algorithm 2's schedule (1 real + {args.rollout_length} imagined minibatch "
            "updates per real step; rows marked 'target rate per real step': tau = 0.005 / (1 + l); rows marked "
            "'l = N' roll N steps, N rollouts every N real steps, 1 + N updates per real step). TVLG: refitted "
            "every 5 real episodes on the last 10 (global NIW prior, the env's observation reward or a quadratic "
            "reward fit), one KL-iLQG step per refit; iLQG-0.5: one episode of the linear-Gaussian controller per NAF "
            "episode. Evaluation: the greedy NAF policy every "
            f"{args.eval_every} real samples on {args.eval_episodes} episodes. Columns as in acceleration.md.\n\n"
        )
        file.write("Speed-up over plain NAF in real episodes to plain NAF's threshold (medians over all seeds, a seed ")
        file.write("that did not reach the threshold counted as beyond the budget; nan: the median seed of NAF or of the ")
        file.write("row did not reach it), and the issue's target in episodes over plain NAF's (r for the row, r_true ")
        file.write("for the true model): r <= (1 + r_true) / 2, i.e. the row recovers at least half the true model's saving, ")
        file.write("(1 - r) / (1 - r_true) >= 0.5 (for ImR (TVLG) with iLQG-x, on at least two of the three tasks; nan ")
        file.write("where the true model saves nothing):\n\n")
        file.write(markdown_table(header, summary) + "\n\n")
        for env_id, tag, table in sections:
            file.write(f"## {env_id}\n\n{table}\n\n![]({tag}.png)\n\n")
        if timing:
            file.write("One TVLG fit + one KL-iLQG step against one true-model iLQG iteration (one thread, medians of 3):\n\n")
            rows = [
                [
                    t["env"],
                    t["horizon"],
                    t["episodes"],
                    f"{1000 * t['tvlg_fit_s']:.1f}",
                    f"{1000 * t['kl_step_s']:.1f}",
                    f"{1000 * t['true_ilqg_iteration_s']:.1f}",
                    f"{t['ratio']:.2f}",
                ]
                for t in timing
            ]
            timing_header = ["env", "T", "episodes", "TVLG fit ms", "KL-iLQG step ms", "true-model iLQG iteration ms", "ratio"]
            file.write(markdown_table(timing_header, rows) + "\n")
        if args.note:
            file.write(f"\n{args.note}\n")
    print(markdown_table(header, summary))


if __name__ == "__main__":
    main()
