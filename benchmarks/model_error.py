"""
Why imagination on learned models does not accelerate: NAF + ImR on a learned model (the NN ensemble or TVLG), run as
``benchmarks/acceleration.py`` / ``learned_models.py`` run it, with the callback's diagnostics on every batch:

- the model error per rollout step k against the true simulator from the same starts under the same actions (RMS
  in units of the real observations' std, and the absolute reward error), over training;
- the ensemble's disagreement along the rollouts;
- the target error: the algorithm's Bellman target on each imagined step against the one on the simulator's step
  from the same state and action (``imagination/target_error_k<k>``);
- the Bellman targets on imagined rows against real ones (mean and largest absolute value);
- the greedy policy's evaluation return.

Writes ``results/<tag>.json`` (every diagnosed batch), ``<tag>.md`` (a table per training phase) and ``<tag>.png``.

    python benchmarks/model_error.py --env Reacher-v5 --model ensemble --samples 10000
    python benchmarks/model_error.py --env sb3_naf/Peg-v0 --model tvlg --samples 4000 --eval-every 500
    python benchmarks/model_error.py --model oracle --spread-tau --rollout-length 3   # Reacher-v5's simulator as a model
"""

import argparse
import itertools
import json
import os
import sys
import time
import warnings
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import RESULTS_DIR, budget_evaluation, markdown_table, meta_markdown, metadata, write_json
from learning import build_experiment, evaluate, make_eval_env


def reacher_oracle() -> Any:
    """
    Reacher-v5's simulator behind the learned-model interface (``--model oracle``): a :class:`BufferFittedModel` that
    "predicts" from observations by setting a private env to the state they encode (joint angles by atan2 of their
    cos / sin, velocities, target) and stepping it. Nothing is learned: the learned-model path of imagination with a
    model as good as the simulator, which separates what model error costs from what the path itself does. (Beyond
    +-pi the elbow's cos / sin do not say on which side of its +-3 rad limit it is: there, about 1 step in 100 under
    random actions, the oracle steps from the wrong side, as any model of these observations must guess.)
    """
    import gymnasium as gym

    from sb3_naf.dynamics.base import BufferFittedModel, StepResult

    class ReacherOracle(BufferFittedModel):
        is_fitted = True
        user_seeded = True

        def __init__(self) -> None:
            self.env = gym.make("Reacher-v5").unwrapped
            self.env.reset(seed=0)
            self.state_dim = self.tangent_dim = 10
            self.action_dim = 2
            self.action_low, self.action_high = self.env.action_space.low, self.env.action_space.high

        def seed(self, seed: int | None = None) -> None:
            pass

        def fit_replay_buffer(self, buffer: Any, **fit_kwargs: Any) -> dict[str, Any]:
            return {}

        def step(self, states: np.ndarray, actions: np.ndarray) -> StepResult:
            next_obs, rewards = np.empty_like(states, dtype=np.float64), np.empty(len(states))
            for i, (obs, action) in enumerate(zip(states, actions, strict=True)):
                qpos = np.concatenate([np.arctan2(obs[2:4], obs[0:2]), obs[4:6]])
                self.env.set_state(qpos, np.concatenate([obs[6:8], np.zeros(2)]))
                next_obs[i], rewards[i], _, _, _ = self.env.step(np.clip(action, self.action_low, self.action_high))
            return StepResult(next_obs, rewards, np.zeros(len(states), dtype=bool))

        def linearize(self, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            raise NotImplementedError

        def reward_expansion(self, states: np.ndarray, actions: np.ndarray) -> Any:
            raise NotImplementedError

    return ReacherOracle()


def make_learned_model(name: str, args: argparse.Namespace) -> Any:
    """The ``--model`` / ``--switch-to`` model: the ensemble (with the run's reward and prediction flags) or the oracle."""
    import gymnasium as gym

    from sb3_naf.dynamics import EnsembleModel

    if name == "oracle":
        if args.env != "Reacher-v5":
            raise ValueError("the oracle exists for Reacher-v5 only")
        return reacher_oracle()
    return EnsembleModel.from_env(
        gym.make(args.env), reward_fn="known" if args.known_reward else None, deterministic=args.mean_prediction
    )


def switch_model(imagination: Any, args: argparse.Namespace, at: int) -> Any:
    """
    A callback that replaces the imagination callback's model by ``--switch-to``'s at ``at`` real steps (fitted on the
    real buffer at once, seeded from the run's seed), before the imagination callback's step: which half of a run the
    model's errors cost. The imagined rows written before the switch stay in the store.
    """
    from stable_baselines3.common.callbacks import BaseCallback

    class SwitchModel(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps == at:
                dynamics = make_learned_model(args.switch_to, args)
                dynamics.seed(args.seed + 1)
                dynamics.prepare_imagination()
                imagination.dynamics = dynamics
                imagination.fit_dynamics()
                print(f"switched the model to {args.switch_to} at {at} real steps", flush=True)
            return True

    return SwitchModel()


def run(args: argparse.Namespace) -> dict[str, Any]:
    """One diagnosed run. :return: the diagnostics, the evaluations and the run's settings"""
    import gymnasium as gym
    import torch as th

    from sb3_naf.callbacks import ImaginationRolloutCallback, LearnedILQGCallback
    from sb3_naf.common.buffers import paper_schedule
    from sb3_naf.dynamics import EnsembleModel, TVLGModel

    th.set_num_threads(1)
    tau = 0.005 if args.spread_tau else None
    experiment = build_experiment("naf", args.env, args.seed, **paper_schedule(1, args.rollout_length, tau=tau))
    model = experiment.model
    callbacks: list[Any] = list(experiment.callbacks)
    if args.model == "ensemble":
        dynamics: Any = EnsembleModel.from_env(
            gym.make(args.env),
            reward_fn="known" if args.known_reward else None,
            deterministic=args.mean_prediction,
            anchored_imagination=args.anchored,
        )
        kwargs: dict[str, Any] = {"model_train_freq": args.model_train_freq}
    elif args.model == "oracle":
        if args.env != "Reacher-v5":
            raise ValueError("--model oracle exists for Reacher-v5 only")
        dynamics, kwargs = reacher_oracle(), {"model_train_freq": args.model_train_freq}
    else:
        dynamics = TVLGModel.from_env(
            gym.make(args.env),
            imagination_noise=not args.mean_prediction,
            prior_strength=args.prior_strength,
            anchored_imagination=args.anchored,
            expansion_reward="fit" if args.fit_expansion else "reward_fn",
        )
        learned = LearnedILQGCallback(dynamics, ilqg_fraction=args.ilqg_fraction, refit_every=5, store_episodes=10)
        callbacks.append(learned)
        # --controller-starts: rollouts only from the iLQG episodes' states (acceleration.py's _cstarts)
        kwargs = {"controller_starts": learned, "agent_starts": False} if args.controller_starts else {}
    length = args.rollout_length
    imagination = ImaginationRolloutCallback(
        dynamics,
        rollout_length=length,
        n_rollouts=length,
        rollout_freq=length,
        model_error_freq=args.model_error_freq,
        target_freq=args.target_freq,
        **kwargs,
    )
    if args.switch_at is not None:
        callbacks.append(switch_model(imagination, args, args.switch_at))
    callbacks.append(imagination)
    eval_env = make_eval_env(experiment, args.seed + 20_000)
    evaluations: list[dict[str, float]] = []
    start = time.perf_counter()

    def record(algo: Any, n_samples: int) -> None:
        mean, std = evaluate(algo, eval_env, args.eval_episodes)
        # the greedy action on the last 1000 real observations: the share of entries at the bounds (mu saturated)
        buffer = algo.replay_buffer
        recent = buffer.observations[max(0, buffer.size() - 1000) : buffer.size(), 0]
        greedy = algo.policy.scale_action(algo.predict(recent, deterministic=True)[0])
        saturation = float(np.mean(np.abs(greedy) > 0.99))
        evaluations.append(
            {"samples": n_samples, "eval_mean": float(mean), "eval_std": float(std), "mu_saturation": saturation}
        )
        last = imagination.model_errors[-1] if imagination.model_errors else None
        error = f", model error k=1 {last['observation'][0]:.3f} k={length} {last['observation'][-1]:.3f}" if last else ""
        print(
            f"{args.env} {args.model} seed {args.seed} @ {n_samples}: return {mean:.2f}, mu at bounds {saturation:.2f}{error}"
        )

    # every real step counted: the iLQG episodes' too
    learned_ilqg = next((c for c in callbacks if isinstance(c, LearnedILQGCallback)), None)
    real = (lambda algo: learned_ilqg.total_timesteps) if learned_ilqg is not None else (lambda algo: algo.num_timesteps)
    callbacks.append(budget_evaluation(real, args.samples, args.eval_every, record))
    model.learn(args.samples, callback=callbacks)
    return {
        "evaluations": evaluations,
        "model_errors": [{k: np.asarray(v).tolist() for k, v in entry.items()} for entry in imagination.model_errors],
        "targets": imagination.target_stats,
        "wall_s": time.perf_counter() - start,
    }


def phases(result: dict[str, Any], n_phases: int) -> list[dict[str, Any]]:
    """The diagnosed batches in ``n_phases`` equal spans of training: mean error per k, disagreement, targets."""
    errors = result["model_errors"]
    if not errors:
        return []
    end = max(entry["num_timesteps"] for entry in errors)
    rows = []
    edges = np.linspace(0, end, n_phases + 1)
    for lo, hi in itertools.pairwise(edges):
        part = [e for e in errors if lo < e["num_timesteps"] <= hi]
        targets = [t for t in result["targets"] if lo < t["num_timesteps"] <= hi]
        if not part:
            continue
        with warnings.catch_warnings():  # all-NaN columns: no disagreement for TVLG, no rollout that long
            warnings.simplefilter("ignore", RuntimeWarning)
            obs = np.nanmean(np.array([e["observation"] for e in part], dtype=float), axis=0)
            reward = np.nanmean(np.array([e["reward"] for e in part], dtype=float), axis=0)
            disagreement = np.nanmean(np.array([e["disagreement"] for e in part], dtype=float), axis=0)
            nan = [np.nan] * len(obs)  # sets run before the target error was measured
            target = np.nanmean(np.array([e.get("target", nan) for e in part], dtype=float), axis=0)
            scale = np.nanmean(np.array([e.get("target_scale", nan) for e in part], dtype=float), axis=0)
            bias = np.nanmean(np.array([e.get("target_bias", nan) for e in part], dtype=float), axis=0)
            signal = np.nanmean(np.array([e.get("target_signal", nan) for e in part], dtype=float), axis=0)
        rows.append(
            {
                "steps": f"{int(lo)}-{int(hi)}",
                "obs_error_k1": obs[0],
                "obs_error_kl": obs[-1],
                "reward_error_k1": reward[0],
                "reward_error_kl": reward[-1],
                "disagreement_k1": disagreement[0],
                "disagreement_kl": disagreement[-1],
                "target_error_k1": target[0],
                "target_error_kl": target[-1],
                "target_bias_k1": bias[0],
                "target_true_abs_k1": scale[0],
                "target_signal_k1": signal[0],
                "target_signal_kl": signal[-1],
                "target_real": np.mean([t["real_mean"] for t in targets]) if targets else np.nan,
                "target_imagined": np.mean([t["imagined_mean"] for t in targets]) if targets else np.nan,
                "target_imagined_absmax": max((t["imagined_absmax"] for t in targets), default=np.nan),
                "target_real_absmax": max((t["real_absmax"] for t in targets), default=np.nan),
            }
        )
    return rows


def plot(result: dict[str, Any], path: str, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    errors = result["model_errors"]
    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    if errors:
        steps = np.array([e["num_timesteps"] for e in errors])
        obs = np.array([e["observation"] for e in errors], dtype=float)
        for k in sorted({0, obs.shape[1] // 2, obs.shape[1] - 1}):
            axes[0].plot(steps, obs[:, k], label=f"k = {k + 1}")
        axes[0].set_yscale("log")
        axes[0].set_xlabel("real env steps")
        axes[0].set_ylabel("obs error (RMS / real std)")
        axes[0].legend()
    targets = result["targets"]
    if targets:
        steps = [t["num_timesteps"] for t in targets]
        axes[1].plot(steps, [t["real_mean"] for t in targets], label="real rows: mean")
        axes[1].plot(steps, [t["imagined_mean"] for t in targets], label="imagined rows: mean")
        axes[1].plot(steps, [t["imagined_absmax"] for t in targets], ":", label="imagined rows: max |y|")
        axes[1].plot(steps, [t["real_absmax"] for t in targets], ":", label="real rows: max |y|")
        axes[1].set_yscale("symlog")
        axes[1].set_xlabel("real env steps")
        axes[1].set_ylabel("Bellman target y")
        axes[1].legend()
    evaluations = result["evaluations"]
    axes[2].plot([e["samples"] for e in evaluations], [e["eval_mean"] for e in evaluations])
    axes[2].set_xlabel("real env steps")
    axes[2].set_ylabel("evaluation return")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="Reacher-v5")
    parser.add_argument("--model", choices=("ensemble", "tvlg", "oracle"), default="ensemble")
    parser.add_argument("--samples", type=int, default=10_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--rollout-length", type=int, default=10)
    parser.add_argument("--spread-tau", action="store_true", help="paper_schedule(tau=0.005): the tau / (1 + l) rows")
    parser.add_argument("--known-reward", action="store_true", help="ensemble: the env's reward of predicted steps")
    parser.add_argument(
        "--mean-prediction", action="store_true", help="the ensemble's elites' mean, TVLG's mean (no imagined noise)"
    )
    parser.add_argument("--ilqg-fraction", type=float, default=0.0, help="TVLG: the iLQG-x episodes' fraction x")
    parser.add_argument("--prior-strength", type=float, default=1.0, help="TVLG: the prior's pseudo-samples n0")
    parser.add_argument("--controller-starts", action="store_true", help="TVLG: rollouts from the iLQG episodes only")
    parser.add_argument(
        "--anchored",
        action="store_true",
        help="TVLG or ensemble: anchored_imagination=True, deviations from the recording (sb3_naf.dynamics.anchored)",
    )
    parser.add_argument(
        "--fit-expansion", action="store_true", help="TVLG: KL-iLQG on the quadratic reward fit (expansion_reward='fit')"
    )
    parser.add_argument("--model-train-freq", type=int, default=1000, help="ensemble refits (acceleration.py: 1000)")
    parser.add_argument("--model-error-freq", type=int, default=1)
    parser.add_argument("--target-freq", type=int, default=250)
    parser.add_argument("--eval-every", type=int, default=1000)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--phases", type=int, default=5)
    parser.add_argument("--switch-at", type=int, default=None, help="replace the model by --switch-to at this step")
    parser.add_argument("--switch-to", choices=("ensemble", "oracle"), default="oracle")
    parser.add_argument("--tag", default=None)
    parser.add_argument("--out", default=RESULTS_DIR)
    parser.add_argument("--render", default=None, help="only rewrite the .md and .png of this earlier result JSON")
    args = parser.parse_args()
    tag = args.tag or f"model_error_{args.model}_{args.env.split('/')[-1]}"
    if args.render is not None:
        with open(args.render) as file:
            saved = json.load(file)
        meta, result = saved.pop("meta"), saved
        tag = os.path.splitext(os.path.basename(args.render))[0]
    else:
        result = run(args)
        meta = metadata()
    result["phases"] = phases(result, args.phases)
    os.makedirs(args.out, exist_ok=True)
    write_json(os.path.join(args.out, f"{tag}.json"), {"meta": meta, **result})
    plot(result, os.path.join(args.out, f"{tag}.png"), f"{args.env}: NAF + ImR ({args.model}), seed {args.seed}")
    header = list(result["phases"][0]) if result["phases"] else []
    cells = [[f"{v:.4g}" if isinstance(v, float) else v for v in row.values()] for row in result["phases"]]
    table = markdown_table(header, cells) if cells else "(no diagnosed batch)"
    returns = ", ".join(f"{e['samples']}: {e['eval_mean']:.2f}" for e in result["evaluations"])
    with open(os.path.join(args.out, f"{tag}.md"), "w") as file:
        file.write(
            f"# Model error of {args.model} imagination on {args.env}\n\n{meta_markdown(meta)}\n\n"
            "Per span of training: the learned rollouts' error against the true simulator at the first and the last "
            "rollout step (RMS over rollouts and dimensions in units of the real observations' std; reward: mean "
            "absolute error), the ensemble's disagreement there, the target error (mean |y_imagined - y_true| of the "
            "Bellman targets on the imagined step and on the simulator's step from the same state and action, at the "
            "first and last rollout step, its signed mean y_imagined - y_true at k = 1, and the mean |y_true| at k = 1 "
            "as its scale), the target signal (mean |y_true - y_recorded|: the simulator's targets under the imagined "
            "actions against those under the episode's recorded actions from the same start, at the first and last "
            "rollout step; blank where the starts carry no recorded continuation), and the Bellman targets on real and "
            "imagined rows.\n\n"
            f"{table}\n\nEvaluation returns (real samples: return): {returns}\n"
        )
    print(table)


if __name__ == "__main__":
    main()
