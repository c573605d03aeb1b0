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


def collect(
    env_id: str, samples: int, seed: int
) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray], list[np.ndarray]]:
    """
    Plain NAF (``zoo_configs/naf.yml``) for ``samples`` steps.

    :return: its episodes' observations, each (T+1, dx), env actions, each (T, du), whether MuJoCo had a contact
        after each step, each (T,) float (1 / 0; NaN for an episode's last step, whose MjData the reset has replaced),
        and the simulator state before each step, each (T, state_size) (``get_sim_state``)
    """
    import torch as th
    from learning import build_experiment
    from stable_baselines3.common.callbacks import BaseCallback

    class Contacts(BaseCallback):
        """``data.ncon > 0`` of the training env after each step (the env is in process: a DummyVecEnv)."""

        def __init__(self) -> None:
            super().__init__()
            self.flags: list[float] = []
            #: the simulator state before each step (after an episode's last step: the next episode's reset state)
            self.states: list[np.ndarray] = []

        def _on_training_start(self) -> None:
            self.states.append(self.training_env.envs[0].unwrapped.get_sim_state())  # type: ignore[attr-defined]

        def _on_step(self) -> bool:
            done = bool(np.asarray(self.locals["dones"])[0])
            base = self.training_env.envs[0].unwrapped  # type: ignore[attr-defined]
            self.flags.append(float("nan") if done else float(base.data.ncon > 0))
            self.states.append(base.get_sim_state())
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
    states = np.asarray(contacts.states[:n])
    # the recorded states are the buffer's observations (a check of the alignment the action response relies on)
    base = model.env.envs[0].unwrapped  # type: ignore[attr-defined]
    assert np.allclose(base.observation_from_state(states[:200]), obs[:200], atol=1e-5), "states and observations differ"
    ends = np.flatnonzero(buffer.dones[:n, 0] > 0)
    episodes_obs, episodes_act, episodes_contact, episodes_state = [], [], [], []
    begin = 0
    for end in ends:
        episodes_obs.append(np.concatenate([obs[begin : end + 1], next_obs[end : end + 1]]))
        episodes_act.append(actions[begin : end + 1])
        episodes_contact.append(flags[begin : end + 1])
        episodes_state.append(states[begin : end + 1])
        begin = end + 1
    return episodes_obs, episodes_act, episodes_contact, episodes_state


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


#: action perturbation (env units, the actions' range is [-1, 1] on the local-model tasks) of the action response
ACTION_DELTA = 0.1


def true_responses(env: Any, states: np.ndarray, actions: np.ndarray, delta: float) -> tuple[np.ndarray, np.ndarray]:
    """
    The true simulator's next observation and its response to the action, by central differences of +-``delta``
    on each action dimension from the recorded simulator states (``frame_skip`` MuJoCo steps, as the env's ``step``).

    :param env: the task's env (unwrapped: a ``NAFMujocoEnv``)
    :param states: (B, state_size) simulator states before the steps
    :param actions: (B, du) env actions, at least ``delta`` inside the bounds
    :return: next observations (B, dx) and the responses d x' / d u (B, dx, du)
    """
    from sb3_naf.dynamics.mujoco_model import MujocoModel

    truth = MujocoModel(env, require_reward=False)
    du = actions.shape[1]
    batch = [actions] + [actions + sign * delta * np.eye(du)[i] for i in range(du) for sign in (1.0, -1.0)]
    next_states = truth.transition(np.concatenate([states] * len(batch)), np.concatenate(batch))
    next_obs = env.observation_from_state(next_states).reshape(len(batch), len(states), -1)
    response = np.stack([(next_obs[1 + 2 * i] - next_obs[2 + 2 * i]) / (2 * delta) for i in range(du)], axis=-1)
    return next_obs[0], response


def response_errors(model_response: np.ndarray, true_response: np.ndarray, scale: np.ndarray) -> dict[str, np.ndarray]:
    """
    :param model_response: (B, dx, du) a model's d x' / d u
    :param true_response: (B, dx, du) the simulator's
    :param scale: (dx,) observation units (std)
    :return: per step (B,): ``relative`` ||J_model - J_true|| / ||J_true|| (Frobenius, in std units), ``cosine``
        <J_model, J_true> / (||J_model|| ||J_true||) and ``gain`` ||J_model|| / ||J_true||
    """
    jm = (model_response / scale[None, :, None]).reshape(len(model_response), -1)
    jt = (true_response / scale[None, :, None]).reshape(len(true_response), -1)
    norm_t = np.maximum(np.linalg.norm(jt, axis=1), 1e-12)
    norm_m = np.maximum(np.linalg.norm(jm, axis=1), 1e-12)
    return {
        "relative": np.linalg.norm(jm - jt, axis=1) / norm_t,
        "cosine": np.sum(jm * jt, axis=1) / (norm_m * norm_t),
        "gain": norm_m / norm_t,
    }


def pooled_linear_response(episodes_obs: list[np.ndarray], episodes_act: list[np.ndarray]) -> np.ndarray:
    """:return: (dx, du) the action block of one least-squares linear model x' = W [x; u; 1] on the given episodes"""
    inputs = np.concatenate([np.c_[o[:-1], a, np.ones(len(a))] for o, a in zip(episodes_obs, episodes_act, strict=True)])
    targets = np.concatenate([o[1:] for o in episodes_obs])
    weights, *_ = np.linalg.lstsq(inputs, targets, rcond=None)
    dx, du = episodes_obs[0].shape[1], episodes_act[0].shape[1]
    return weights[dx : dx + du].T


ENSEMBLE_FIT = "NN ensemble (7 members, 5 elites), the elite mean's Jacobian, all earlier episodes"


def action_response(
    env: Any,
    episodes_obs: list[np.ndarray],
    episodes_act: list[np.ndarray],
    episodes_state: list[np.ndarray],
    fit_points: Any,
    refit_every: int,
    scale: np.ndarray,
    seed: int,
) -> tuple[list[dict[str, Any]], dict[str, float], list[dict[str, float]]]:
    """
    What each fit says the action does, against the simulator: at every held-out step (the next ``refit_every``
    episodes after a fit, their real states and actions), the response of the next observation to the action,
    d x' / d u (TVLG: the mean prediction's action block B_t of F_t; the ensemble: its elite mean's Jacobian; the
    simulator: central differences of :data:`ACTION_DELTA` from the recorded state). Imagination rollouts act with
    the policy's noisy actions, not the recorded ones: what the imagined rows add to the real ones is exactly this
    response.

    :return: one row per fit kind (medians over held-out steps of ``response_errors``), a check of the truth (the
        largest difference between the simulator's next observation from the recorded state and the recorded one) and,
        for the benchmarks' fit, the error of its response to an action deviation du ~ N(0, :data:`DEVIATION_STD`^2)
        against the deviation's own effect, by tenths of the deviation's Mahalanobis norm under the fit's action
        precision at t (:func:`by_excitation`)
    """
    from sb3_naf.dynamics import EnsembleModel, TVLGModel

    fits: list[tuple[str, int, dict[str, Any] | None]] = [
        ("TVLG, global prior, n0 = 1, N = 10 (the benchmarks' fit)", 10, {}),
        ("TVLG, global prior, n0 = 1e4, N = 40", 40, {"prior_strength": 1e4}),
        ("TVLG, GMM prior, n0 = 1, N = 10", 10, {"prior": "gmm"}),
        ("one linear model on all earlier episodes", 10**9, None),
        ("one linear model on the last 10 episodes", 10, None),
        # the anchored ensemble's response (sb3_naf.dynamics.anchored): an MBPO-size ensemble refitted, continuing
        # from its weights as ImaginationRolloutCallback does, on all earlier transitions (its reward head on zeros)
        (ENSEMBLE_FIT, 10**9, None),
    ]
    ensemble = EnsembleModel.from_env(env, seed=seed, device="cpu")
    per_kind: dict[str, list[dict[str, np.ndarray]]] = {name: [] for name, _, _ in fits}
    deviations: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # (error, signal, norm) of the benchmarks' fit
    rng = np.random.default_rng(seed)
    truth_gap = 0.0
    obs_all, act_all, len_all = pad(episodes_obs, episodes_act)
    delta = ACTION_DELTA
    for n in fit_points:
        held = range(n, n + refit_every)
        nxt = np.concatenate([episodes_obs[e][1:] for e in held])
        states = np.concatenate([episodes_state[e] for e in held])
        low, high = env.action_space.low + delta, env.action_space.high - delta
        act = np.clip(np.concatenate([episodes_act[e] for e in held]), low, high)
        time = np.concatenate([np.arange(len(episodes_act[e])) for e in held])
        inside = np.concatenate([np.all(np.abs(episodes_act[e]) <= high, axis=1) for e in held])
        true_next, true_response = true_responses(env, states, act, delta)
        truth_gap = max(truth_gap, float(np.max(np.abs(true_next[inside] - nxt[inside]))) if inside.any() else 0.0)
        for name, window, kwargs in fits:
            begin = max(0, n - window)
            if name == ENSEMBLE_FIT:
                earlier_obs = np.concatenate([o[:-1] for o in episodes_obs[:n]])
                earlier_next = np.concatenate([o[1:] for o in episodes_obs[:n]])
                ensemble.fit(earlier_obs, np.concatenate(episodes_act[:n]), earlier_next, np.zeros(len(earlier_obs)))
                observations = np.concatenate([episodes_obs[e][:-1] for e in held])
                response = ensemble.linearize(observations, act)[1]
            elif kwargs is None:
                block = pooled_linear_response(episodes_obs[begin:n], episodes_act[begin:n])
                response = np.broadcast_to(block, true_response.shape)
            else:
                model = TVLGModel.from_env(env, seed=seed, **kwargs)
                model.fit(obs_all[begin:n], act_all[begin:n], lengths=len_all[begin:n])
                dx = model.observation_dim
                steps = np.minimum(time, model.horizon - 1)
                response = model.F[steps][:, :, dx:]
                if name == fits[0][0]:
                    deviations.append(deviation_errors(response, true_response, model.input_precision[steps], scale, rng))
            per_kind[name].append(response_errors(response, true_response, scale))
    rows = []
    for name, parts in per_kind.items():
        merged = {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}
        rows.append(
            {
                "fit": name,
                "steps": len(merged["relative"]),
                "relative": float(np.median(merged["relative"])),
                "cosine": float(np.median(merged["cosine"])),
                "cosine_below_0.5": float(np.mean(merged["cosine"] < 0.5)),
                "gain": float(np.median(merged["gain"])),
            }
        )
    return rows, {"max_abs_next_observation_difference": truth_gap}, by_excitation(deviations)


def deviation_errors(
    response: np.ndarray, true_response: np.ndarray, input_precision: np.ndarray, scale: np.ndarray, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    One action deviation du ~ N(0, :data:`DEVIATION_STD`^2) per step: the model's error on its effect, the effect
    itself and how far du lies from the actions the fit saw at t.

    :param response: (B, dx, du) the model's d x' / d u
    :param true_response: (B, dx, du) the simulator's
    :param input_precision: (B, dx + du, dx + du) the precision of the fit's inputs [x; u] at each step's t
    :param scale: (dx,) observation units (std)
    :return: per step (B,): ||(B - J) du|| and ||J du|| (std units), and sqrt(du^T Lambda_uu du / du) with Lambda_uu
        the action block of the input precision (the spread of u the fit saw at t, given x)
    """
    du_dim = response.shape[2]
    deviation = rng.normal(0.0, DEVIATION_STD, size=(len(response), du_dim))
    error = np.linalg.norm(np.einsum("bij,bj->bi", response - true_response, deviation) / scale, axis=1)
    signal = np.linalg.norm(np.einsum("bij,bj->bi", true_response, deviation) / scale, axis=1)
    action_precision = input_precision[:, -du_dim:, -du_dim:]
    norm = np.sqrt(np.maximum(np.einsum("bi,bij,bj->b", deviation, action_precision, deviation), 0.0) / du_dim)
    return error, signal, norm


def by_excitation(deviations: list[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> list[dict[str, float]]:
    """:return: per tenth of the deviations' norm: its range, the steps, mean error, mean effect and their ratio"""
    error, signal, norm = (np.concatenate(parts) for parts in zip(*deviations, strict=True))
    bands = []
    for lo, hi in itertools.pairwise(np.quantile(norm, np.linspace(0.0, 1.0, 11))):
        rows_in = (norm >= lo) & (norm <= hi)
        bands.append(
            {
                "norm_from": float(lo),
                "norm_to": float(hi),
                "steps": int(rows_in.sum()),
                "error": float(np.mean(error[rows_in])),
                "signal": float(np.mean(signal[rows_in])),
                "ratio": float(np.mean(error[rows_in]) / np.mean(signal[rows_in])),
            }
        )
    return bands


#: std (env units) of the action deviations of the anchored-prediction check: about the difference of two draws of
#: the zoo's N(0, 0.3) exploration noise (the imagined policy's action against the recorded one)
DEVIATION_STD = 0.4


def anchored_errors(
    env: Any,
    episodes_obs: list[np.ndarray],
    episodes_act: list[np.ndarray],
    episodes_state: list[np.ndarray],
    fit_points: Any,
    refit_every: int,
    scale: np.ndarray,
    seed: int,
) -> list[dict[str, Any]]:
    """
    Predictions of the held-out episodes under **changed** actions (the recorded ones plus N(0, DEVIATION_STD^2) per
    step, clipped), against the simulator from the recorded states, k steps open loop:

    - free: the TVLG mean prediction x_{t+j+1} = F_{t+j} [x_{t+j}; u_{t+j}] + f_{t+j} from the real x_t (what
      ``TVLGModel.imagine`` does);
    - anchored: the real trajectory plus the model's deviation, x_{t+j} = x^real_{t+j} + d_j with d_0 = 0 and
      d_{j+1} = A_{t+j} d_j + B_{t+j} (u_{t+j} - u^real_{t+j}), (A, B) the blocks of F_{t+j}: the linear model is used
      only for the change the other actions make, as iLQG uses it around its nominal trajectory;
    - the real trajectory itself (the recorded x^real_{t+k}: what the changed actions do is ignored);

    :return: rows ``{"prediction", "k", "error"}`` (RMS over starts and dimensions, std units; medians over fits)
    """
    from sb3_naf.dynamics import TVLGModel
    from sb3_naf.dynamics.mujoco_model import MujocoModel

    truth = MujocoModel(env, require_reward=False)
    rng = np.random.default_rng(seed + 1)
    obs_all, act_all, len_all = pad(episodes_obs, episodes_act)
    low, high = env.action_space.low.astype(np.float64), env.action_space.high.astype(np.float64)
    per: dict[tuple[str, int], list[float]] = {}
    for n in fit_points:
        model = TVLGModel.from_env(env, seed=seed)
        begin = max(0, n - 10)
        model.fit(obs_all[begin:n], act_all[begin:n], lengths=len_all[begin:n])
        dx = model.observation_dim
        for k in STEPS:
            sq: dict[str, list[np.ndarray]] = {"free": [], "anchored": [], "real trajectory": []}
            for e in range(n, n + refit_every):
                obs, act, states = episodes_obs[e], episodes_act[e], episodes_state[e]
                starts = np.arange(len(act) - k + 1)
                if len(starts) == 0:
                    continue
                changed = np.clip(
                    act[starts[:, None] + np.arange(k)] + DEVIATION_STD * rng.standard_normal((len(starts), k, act.shape[1])),
                    low,
                    high,
                )
                sim = states[starts]
                free = obs[starts].copy()
                dev = np.zeros_like(free)
                for j in range(k):
                    t = np.minimum(starts + j, model.horizon - 1)
                    sim = truth.transition(sim, changed[:, j])
                    free = model._mean_next(free, changed[:, j], t)
                    recorded = np.clip(act[starts + j], low, high)
                    dev = np.einsum("bij,bj->bi", model.F[t][:, :, :dx], dev) + np.einsum(
                        "bij,bj->bi", model.F[t][:, :, dx:], changed[:, j] - recorded
                    )
                true_next = env.observation_from_state(sim)
                real = obs[starts + k]
                sq["free"].append(((free - true_next) / scale) ** 2)
                sq["anchored"].append(((real + dev - true_next) / scale) ** 2)
                sq["real trajectory"].append(((real - true_next) / scale) ** 2)
            for name, parts in sq.items():
                per.setdefault((name, k), []).append(float(np.sqrt(np.mean(np.concatenate(parts)))))
    return [{"prediction": name, "k": k, "error": float(np.median(v))} for (name, k), v in per.items()]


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

    episodes_obs, episodes_act, episodes_contact, episodes_state = collect(args.env, args.samples, args.seed)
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
    response_rows, truth_check, excitation = action_response(
        env.unwrapped, episodes_obs, episodes_act, episodes_state, fit_points, args.refit_every, scale, args.seed
    )
    print("action response", response_rows, truth_check, flush=True)
    anchored = anchored_errors(
        env.unwrapped, episodes_obs, episodes_act, episodes_state, fit_points, args.refit_every, scale, args.seed
    )
    print("anchored", anchored, flush=True)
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
        "action_response": response_rows,
        "action_response_truth_check": truth_check,
        "action_response_by_excitation": excitation,
        "anchored": anchored,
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
        + "\n\nWhat each fit says the action does (the response of the next observation to the action, d x' / d u, at "
        "every held-out step, in std units), against the true simulator's (central differences of "
        f"+-{ACTION_DELTA} per action dimension from the recorded MuJoCo state; its unperturbed step reproduces the "
        f"recorded next observation to {truth_check['max_abs_next_observation_difference']:.1e}). Relative error: "
        "||J_model - J_true|| / ||J_true||; cosine: of the two as vectors; gain: ||J_model|| / ||J_true||; medians "
        "over the held-out steps:\n\n"
        + markdown_table(
            ["fit", "steps", "relative error", "cosine", "steps with cosine < 0.5", "gain"],
            [
                [
                    r["fit"],
                    r["steps"],
                    f"{r['relative']:.3f}",
                    f"{r['cosine']:.3f}",
                    f"{r['cosine_below_0.5']:.0%}",
                    f"{r['gain']:.3f}",
                ]
                for r in response_rows
            ],
        )
        + "\n\nThe benchmarks' fit on an action deviation du ~ N(0, "
        f"{DEVIATION_STD}^2) at each held-out step (about an imagined policy's noisy action against the recorded one): "
        "the error of its predicted effect ||(B_t - J_true) du|| against the effect itself ||J_true du|| (std units, "
        "means), by tenths of the deviation's Mahalanobis norm under the fit's action precision at t (the action "
        "block of its input precision: how far du leaves the spread of the actions the fit saw there, given x):\n\n"
        + markdown_table(
            ["deviation norm", "steps", "error of the effect", "effect", "error / effect"],
            [
                [
                    f"{b['norm_from']:.2f} - {b['norm_to']:.2f}",
                    b["steps"],
                    f"{b['error']:.3f}",
                    f"{b['signal']:.3f}",
                    f"{b['ratio']:.2f}",
                ]
                for b in excitation
            ],
        )
        + "\n\nPredictions under changed actions (the recorded ones plus N(0, "
        f"{DEVIATION_STD}^2) per step: about how far an imagined policy's noisy action lies from the recorded one), "
        "k steps open loop from the held-out real states, against the simulator from the recorded MuJoCo states; RMS "
        "in std units, medians over the fits (the benchmarks' fit). Free: the TVLG mean prediction from the real x_t "
        "(what imagination does); anchored: the real trajectory plus the model's deviation d_{j+1} = A d_j + B (u - "
        "u_real), the linear model used only for what the changed actions change; real trajectory: the changed "
        "actions ignored:\n\n"
        + markdown_table(
            ["prediction", *[f"k = {k}" for k in STEPS]],
            [
                [
                    name,
                    *[f"{next(a['error'] for a in anchored if a['prediction'] == name and a['k'] == k):.3f}" for k in STEPS],
                ]
                for name in dict.fromkeys(a["prediction"] for a in anchored)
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
