"""
How well the TVLG model predicts the episodes it is used on: plain NAF's real episodes on a local-model task (the
data ImR on TVLG imagines from), a :class:`sb3_naf.dynamics.TVLGModel` fitted every ``--refit-every`` episodes on the
last N (``LearnedILQGCallback``'s refit), and its open-loop prediction of the **next** ``--refit-every`` episodes
(those it serves until the next refit) from each of their real states at its time index, under their real actions.

Errors: RMS over rollouts and dimensions in units of each observation dimension's std over all the data, at rollout
steps k = 1, 3 and 10, for the mean prediction and for one sample of x' ~ N(F z + f, Sigma) per step (what imagination
draws by default); "no change" (x_{t+k} = x_t) is the scale a model must beat. Fit variants: the window N, the prior
(global, GMM, none) and its strength n0.

Writes ``results/<tag>.{md,json}``.

    python benchmarks/tvlg_fit.py --env sb3_naf/Peg-v0 --samples 6000
"""

import argparse
import itertools
import os
import sys
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import RESULTS_DIR, markdown_table, meta_markdown, metadata, write_json

#: (name, window N, TVLGModel kwargs)
VARIANTS: list[tuple[str, int, dict[str, Any]]] = [
    ("global prior, n0 = 1, N = 10 (the benchmarks' fit)", 10, {}),
    ("global prior, n0 = 1, N = 20", 20, {}),
    ("global prior, n0 = 1, N = 40", 40, {}),
    ("global prior, n0 = 10, N = 10", 10, {"prior_strength": 10.0}),
    ("global prior, n0 = 100, N = 10", 10, {"prior_strength": 100.0}),
    ("global prior, n0 = 100, N = 40", 40, {"prior_strength": 100.0}),
    ("global prior, n0 = 1e4, N = 40 (about one linear model, offsets per t)", 40, {"prior_strength": 1e4}),
    ("GMM prior, n0 = 1, N = 10", 10, {"prior": "gmm"}),
]
STEPS = (1, 3, 10)


def collect(env_id: str, samples: int, seed: int) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]]:
    """
    Plain NAF (``zoo_configs/naf.yml``) for ``samples`` steps.

    :return: its episodes' observations, each (T+1, dx), env actions, each (T, du), and whether MuJoCo had a contact
        after each step, each (T,) float (1 / 0; NaN for an episode's last step, whose MjData the reset has replaced)
    """
    import torch as th
    from learning import build_experiment
    from stable_baselines3.common.callbacks import BaseCallback

    class Contacts(BaseCallback):
        """``data.ncon > 0`` of the training env after each step (the env is in process: a DummyVecEnv)."""

        def __init__(self) -> None:
            super().__init__()
            self.flags: list[float] = []

        def _on_step(self) -> bool:
            done = bool(np.asarray(self.locals["dones"])[0])
            data = self.training_env.envs[0].unwrapped.data  # type: ignore[attr-defined]
            self.flags.append(float("nan") if done else float(data.ncon > 0))
            return True

    th.set_num_threads(1)
    experiment = build_experiment("naf", env_id, seed)
    model = experiment.model
    contacts = Contacts()
    model.learn(samples, callback=contacts)
    buffer = model.replay_buffer
    n = buffer.size()
    obs = buffer.observations[:n, 0].reshape(n, -1).astype(np.float64)
    next_obs = buffer.next_observations[:n, 0].reshape(n, -1).astype(np.float64)
    actions = model.policy.unscale_action(buffer.actions[:n, 0]).astype(np.float64)
    flags = np.asarray(contacts.flags[:n])
    ends = np.flatnonzero(buffer.dones[:n, 0] > 0)
    episodes_obs, episodes_act, episodes_contact = [], [], []
    begin = 0
    for end in ends:
        episodes_obs.append(np.concatenate([obs[begin : end + 1], next_obs[end : end + 1]]))
        episodes_act.append(actions[begin : end + 1])
        episodes_contact.append(flags[begin : end + 1])
        begin = end + 1
    return episodes_obs, episodes_act, episodes_contact


def pad(episodes_obs: list[np.ndarray], episodes_act: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:return: observations (N, T+1, dx) NaN-padded, actions (N, T, du), lengths (N,)"""
    horizon = max(len(a) for a in episodes_act)
    dx, du = episodes_obs[0].shape[1], episodes_act[0].shape[1]
    obs = np.full((len(episodes_obs), horizon + 1, dx), np.nan)
    act = np.zeros((len(episodes_act), horizon, du))
    lengths = np.array([len(a) for a in episodes_act])
    for i, (o, a) in enumerate(zip(episodes_obs, episodes_act, strict=True)):
        obs[i, : len(o)] = o
        act[i, : len(a)] = a
    return obs, act, lengths


def open_loop_errors(
    model: Any, obs: np.ndarray, act: np.ndarray, lengths: np.ndarray, scale: np.ndarray, rng: np.random.Generator, noise: bool
) -> dict[int, float]:
    """
    :param obs: (E, T+1, dx) held-out episodes
    :param act: (E, T, du)
    :return: k -> RMS error (std units) of the k-step open-loop prediction from every real x_t with t + k <= length
    """
    errors: dict[int, list[np.ndarray]] = {k: [] for k in STEPS}
    kmax = max(STEPS)
    for e in range(len(obs)):
        length = int(lengths[e])
        x = obs[e, :length].copy()  # starts at t = 0..length-1
        t = np.arange(length)
        for k in range(1, kmax + 1):
            alive = t + k - 1 < length
            if not alive.any():
                break
            steps = np.minimum(t[alive] + k - 1, model.horizon - 1)
            u = np.clip(act[e, t[alive] + k - 1], model.action_low, model.action_high)
            x_next = model._mean_next(x[alive], u, steps)
            if noise:
                x_next = x_next + np.einsum("bij,bj->bi", model._chol[steps], rng.standard_normal(x_next.shape))
            x[alive] = x_next
            if k in errors:
                truth = obs[e, t[alive] + k]
                errors[k].append(((x[alive] - truth) / scale) ** 2)
            x[~alive] = np.nan
    return {k: float(np.sqrt(np.mean(np.concatenate(v)))) if v else float("nan") for k, v in errors.items()}


def errors_by_distance(
    model: Any, obs: np.ndarray, act: np.ndarray, lengths: np.ndarray, scale: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    :return: per held-out step: the model's input distance (``TVLGModel.disagreement``) (M,), the squared one-step
        errors of its mean prediction and those of "no change" per observation dimension (std units), (M, dx) each
    """
    distance, error, still = [], [], []
    for e in range(len(obs)):
        length = int(lengths[e])
        x, u, truth = obs[e, :length], act[e, :length], obs[e, 1 : length + 1]
        states = model.states_from_observations(x, np.arange(length))
        distance.append(model.disagreement(states, u))
        error.append(((model.transition(states, u)[:, :-1] - truth) / scale) ** 2)
        still.append(((x - truth) / scale) ** 2)
    return np.concatenate(distance), np.concatenate(error), np.concatenate(still)


def pooled_linear_in_sample(episodes_obs: list[np.ndarray], episodes_act: list[np.ndarray], scale: np.ndarray) -> np.ndarray:
    """:return: (dx,) RMS error per observation dimension of one least-squares linear model x' = W [x; u; 1] fitted
    on all transitions and judged on them (in sample): what any linear model in these coordinates leaves"""
    inputs = np.concatenate([np.c_[o[:-1], a, np.ones(len(a))] for o, a in zip(episodes_obs, episodes_act, strict=True)])
    targets = np.concatenate([o[1:] for o in episodes_obs])
    weights, *_ = np.linalg.lstsq(inputs, targets, rcond=None)
    return np.sqrt(np.mean(((inputs @ weights - targets) / scale) ** 2, axis=0))


def no_change_errors(obs: np.ndarray, lengths: np.ndarray, scale: np.ndarray) -> dict[int, float]:
    out = {}
    for k in STEPS:
        parts = [((obs[e, k : int(lengths[e]) + 1] - obs[e, : int(lengths[e]) + 1 - k]) / scale) ** 2 for e in range(len(obs))]
        out[k] = float(np.sqrt(np.mean(np.concatenate(parts))))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="sb3_naf/Peg-v0")
    parser.add_argument("--samples", type=int, default=6000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--refit-every", type=int, default=5)
    parser.add_argument("--first-fit", type=int, default=10, help="episodes before the first fit")
    parser.add_argument("--tag", default=None)
    parser.add_argument("--out", default=RESULTS_DIR)
    args = parser.parse_args()

    import gymnasium as gym

    import sb3_naf  # noqa: F401  (registers the envs)
    from sb3_naf.dynamics import TVLGModel

    episodes_obs, episodes_act, episodes_contact = collect(args.env, args.samples, args.seed)
    obs_all, act_all, len_all = pad(episodes_obs, episodes_act)
    flat = np.concatenate(episodes_obs)
    scale = np.maximum(flat.std(axis=0), 1e-8)
    env = gym.make(args.env)
    rows: list[dict[str, Any]] = []
    fit_points = range(args.first_fit, len(episodes_obs) - args.refit_every + 1, args.refit_every)
    held_out = [slice(n, n + args.refit_every) for n in fit_points]
    baseline = [no_change_errors(obs_all[h], len_all[h], scale) for h in held_out]
    by_distance: list[tuple[np.ndarray, ...]] = []
    for name, window, kwargs in VARIANTS:
        rng = np.random.default_rng(args.seed)
        per_fit: list[dict[str, Any]] = []
        for n, h in zip(fit_points, held_out, strict=True):
            begin = max(0, n - window)
            model = TVLGModel.from_env(env, seed=args.seed, **kwargs)
            model.fit(obs_all[begin:n], act_all[begin:n], lengths=len_all[begin:n])
            if name == VARIANTS[0][0]:  # the benchmarks' fit
                by_distance.append(errors_by_distance(model, obs_all[h], act_all[h], len_all[h], scale))
            mean = open_loop_errors(model, obs_all[h], act_all[h], len_all[h], scale, rng, noise=False)
            sample = open_loop_errors(model, obs_all[h], act_all[h], len_all[h], scale, rng, noise=True)
            per_fit.append({"episodes": n, "mean": mean, "sample": sample})
        row: dict[str, Any] = {"variant": name, "window": window, "kwargs": kwargs, "fits": per_fit}
        for kind in ("mean", "sample"):
            for k in STEPS:
                row[f"{kind}_k{k}"] = float(np.median([fit[kind][k] for fit in per_fit]))
        rows.append(row)
        print(name, {key: round(value, 4) for key, value in row.items() if key.startswith(("mean_", "sample_"))}, flush=True)
    no_change = {f"k{k}": float(np.median([b[k] for b in baseline])) for k in STEPS}
    # the benchmarks' fit: held-out one-step errors by tenths of the input distance
    distance, error_dims, still_dims = (np.concatenate(parts) for parts in zip(*by_distance, strict=True))
    error, still = np.sqrt(error_dims.mean(axis=1)), np.sqrt(still_dims.mean(axis=1))
    per_dimension = {
        "model": np.sqrt(error_dims.mean(axis=0)).tolist(),
        "no_change": np.sqrt(still_dims.mean(axis=0)).tolist(),
        "pooled_linear_in_sample": pooled_linear_in_sample(episodes_obs, episodes_act, scale).tolist(),
    }
    # the same held-out one-step errors split by whether the true step ended in contact (MuJoCo's ncon > 0)
    contact = np.concatenate(
        [np.concatenate([episodes_contact[e][: len_all[e]] for e in range(len(episodes_obs))[h]]) for h in held_out]
    )
    by_contact = []
    for name, rows_in in (("contact", contact == 1.0), ("no contact", contact == 0.0)):
        if rows_in.any():
            by_contact.append(
                {
                    "steps": name,
                    "n": int(rows_in.sum()),
                    "error": float(np.sqrt(np.mean(error[rows_in] ** 2))),
                    "no_change": float(np.sqrt(np.mean(still[rows_in] ** 2))),
                    "mean_distance": float(np.mean(distance[rows_in])),
                }
            )
    edges = np.quantile(distance, np.linspace(0.0, 1.0, 11))
    bands = []
    for lo, hi in itertools.pairwise(edges):
        rows_in = (distance >= lo) & (distance <= hi)
        bands.append(
            {
                "distance_from": float(lo),
                "distance_to": float(hi),
                "steps": int(rows_in.sum()),
                "error": float(np.sqrt(np.mean(error[rows_in] ** 2))),
                "no_change": float(np.sqrt(np.mean(still[rows_in] ** 2))),
            }
        )
    tag = args.tag or f"tvlg_fit_{args.env.split('/')[-1]}"
    meta = metadata()
    result = {
        "meta": meta,
        "args": vars(args),
        "episodes": len(episodes_obs),
        "no_change": no_change,
        "rows": rows,
        "by_distance": bands,
        "by_contact": by_contact,
        "per_dimension": per_dimension,
    }
    write_json(os.path.join(args.out, f"{tag}.json"), result)
    header = ["fit"] + [f"mean, k = {k}" for k in STEPS] + [f"sample, k = {k}" for k in STEPS]
    table = [
        [r["variant"]] + [f"{r[f'mean_k{k}']:.3f}" for k in STEPS] + [f"{r[f'sample_k{k}']:.3f}" for k in STEPS] for r in rows
    ]
    table.append(["no change (x_{t+k} = x_t)"] + [f"{no_change[f'k{k}']:.3f}" for k in STEPS] + [""] * len(STEPS))
    text = (
        f"# TVLG open-loop prediction of the next episodes on {args.env}\n\n{meta_markdown(meta)}\n\n"
        f"Plain NAF's {len(episodes_obs)} episodes ({args.samples} steps, seed {args.seed}); a fit every "
        f"{args.refit_every} episodes from episode {args.first_fit} on the last N, each judged on the next "
        f"{args.refit_every} episodes: RMS error of the k-step open-loop prediction from their real states under their "
        "real actions, in units of each observation dimension's std; medians over the fits.\n\n"
        + markdown_table(header, table)
        + "\n\nThe benchmarks' fit (the first row), its held-out one-step errors by tenths of its input distance "
        "(`TVLGModel.disagreement`: the Mahalanobis distance of [x; u] from the fit's data at t, per input dimension; "
        "`max_disagreement` cuts imagined rollouts by it):\n\n"
        + markdown_table(
            ["input distance", "steps", "model error, k = 1", "no change, k = 1", "model / no change"],
            [
                [
                    f"{b['distance_from']:.2f} - {b['distance_to']:.2f}",
                    b["steps"],
                    f"{b['error']:.3f}",
                    f"{b['no_change']:.3f}",
                    f"{b['error'] / b['no_change']:.2f}",
                ]
                for b in bands
            ],
        )
        + "\n\nThe same held-out one-step errors by whether the true step ended with a MuJoCo contact (`data.ncon > 0`; "
        "an episode's last step is left out):\n\n"
        + markdown_table(
            ["steps", "count", "model error, k = 1", "no change, k = 1", "model / no change", "mean input distance"],
            [
                [
                    b["steps"],
                    b["n"],
                    f"{b['error']:.3f}",
                    f"{b['no_change']:.3f}",
                    f"{b['error'] / b['no_change']:.2f}",
                    f"{b['mean_distance']:.2f}",
                ]
                for b in by_contact
            ],
        )
        + "\n\nThe benchmarks' fit per observation dimension (held-out one-step RMS error, std units), against no change "
        "and against one linear model fitted on all transitions and judged on them (in sample):\n\n"
        + markdown_table(
            ["", *[str(i) for i in range(len(scale))]],
            [[name.replace("_", " "), *[f"{v:.3f}" for v in values]] for name, values in per_dimension.items()],
        )
        + "\n"
    )
    with open(os.path.join(args.out, f"{tag}.md"), "w") as file:
        file.write(text)
    print(text)


if __name__ == "__main__":
    main()
