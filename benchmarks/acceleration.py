"""
Model-based acceleration, the paper's Table 2 side by side: NAF with imagination rollouts (ImR, Algorithm 2) and MPC
episodes, at equal budgets of real env samples (every real step counted, MPC's included).

Variants (``--variants``):

- ``naf``: plain NAF (``zoo_configs/naf.yml``: I = 1 update per env step, Gaussian noise 0.1)
- ``naf_mpc0.5``: NAF + MPC-0.5 (one MPC episode per NAF episode; iLQG MPC on the true model)
- ``naf_imr``: NAF + ImR on the true model (``ImaginationRolloutCallback("true")``, l = ``--rollout-length``,
  Algorithm 2's schedule: each env step I = 1 update on a real and I * l on imagined minibatches)
- ``naf_imr_tau``: ``naf_imr`` with the target network's Polyak rate spread over each real step's 1 + l updates
  (``paper_schedule(1, l, tau=0.005)``: tau = 0.005 / (1 + l) per update while imagining), so it moves per real step
  as plain NAF's does
- ``naf_imr_mpc0.5``, ``naf_imr_mpc1``: ImR with MPC-0.5 / MPC-1 (the paper's "ImR,0.5" and "ImR,1" rows)
- ``naf_imr_ensemble``: ImR on a learned probabilistic NN ensemble (``EnsembleModel``), refitted every 1000 steps
- ``naf_imr_ensemble_known``, ``..._guard``, ``..._tau`` and their combinations: the ensemble with the env's known
  reward of predicted steps (``EnsembleModel(reward_fn="known")``), with imagination paused after a refit whose
  one-step validation error exceeds ``VALIDATION_BOUND`` (``max_validation_error``), with the target rate spread
  over the 1 + l updates of a real step (``_tau``), with the elites' mean prediction instead of a random elite's
  sample (``_mean``: ``EnsembleModel(deterministic=True)``), with l = N (``_l<N>``), with imagination off after N real
  episodes (``_stop<N>``), with an imagined store that holds only the rows of one refit period (``_fresh``), and
  with no imagination before N real steps (``_from<N>``) or with each rollout cut before its first step where the
  elites disagree by more than x (``_dis<x>``: ``max_disagreement``)
- ``td3_imr``: SB3's TD3 (``zoo_configs/td3.yml``) + ImR on the true model, the same schedule
- ``naf_imr_tvlg``, ``naf_ilqg0.5``, ``naf_imr_tvlg_ilqg0.5``: learned local models (``LearnedILQGCallback``: TVLG
  refits every 5 real episodes on the last 10, one KL-iLQG step each; ImR from the TVLG model and / or iLQG-0.5
  episodes), run by ``benchmarks/learned_models.py``; ``_mean``: the TVLG mean prediction
  (``TVLGModel(imagination_noise=False)``), ``_dis<x>``: each rollout cut before its first step whose input distance
  from the fit's data at its t exceeds x (``TVLGModel.disagreement``), ``_prior<N>``: the fit's prior with N
  pseudo-samples (``TVLGModel(prior_strength=N)``), ``_cstarts``: rollouts only from the iLQG episodes' states
  (``ImaginationRolloutCallback(controller_starts=..., agent_starts=False)``), ``_fitexp``: KL-iLQG on the quadratic
  reward fit, imagination on the env's reward (``TVLGModel(expansion_reward="fit")``), ``_anchor``: each imagined step
  the recorded real trajectory plus the linear model's deviation (``TVLGModel(anchored_imagination=True)``)

Each run evaluates the greedy policy every ``--eval-every`` real samples (deterministic, on a separate seeded env),
and at its end re-evaluates its final policy and its best evaluation's policy on the same ``--reeval-episodes`` fresh
episodes (the collapse rule's inputs: a best picked as the largest of many 10-episode means is biased upwards).
Table 2's form: best evaluation return and the real episodes needed to come within 5% of that best value; also the
episodes to plain NAF's threshold (within 5% of plain NAF's mean best) and their ratio to plain NAF's. Speed, in
the same run: imagined transitions per second with the true model against raw ``mujoco.rollout`` of the same states
and actions on one thread, and wall time per real step of each variant.

One CSV per run under ``results/<tag>_runs/`` (resumable); ``--aggregate-only`` rebuilds the tables and the plot.

    python benchmarks/acceleration.py --jobs 2
    python benchmarks/acceleration.py --variants naf naf_imr --samples 10000 --seeds 0 --tag smoke --out /tmp/bench
"""

import argparse
import csv
import os
import sys

# One BLAS thread per run (before numpy loads OpenBLAS): two runs share the 2 cores, and threaded BLAS makes the TVLG
# fits' small matrix products about 13x slower on a busy machine.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
import time
from typing import Any

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import RESULTS_DIR, benchmark_mpc_factory, budget_evaluation, markdown_table, meta_markdown, metadata, write_json
from learning import build_experiment, evaluate, make_eval_env
from runner import add_arguments as add_runner_arguments
from runner import run_grid

#: the ``_guard`` variants' ``max_validation_error``: between the ensemble's one-step errors of good refits (0.1-0.2 of
#: the real observations' std on Reacher-v5) and the refit that made NAF's targets diverge there (0.5),
#: benchmarks/results/model_error_ensemble_Reacher-v5.md
VALIDATION_BOUND = 0.3
FIELDS = ["samples", "agent_timesteps", "mpc_timesteps", "imagined", "eval_mean", "eval_std", "wall_s", "fit_s"]
VARIANTS = (
    "naf",
    "naf_mpc0.5",
    "naf_imr",
    "naf_imr_tau",
    "naf_imr_mpc0.5",
    "naf_imr_mpc0.5_tau",
    "naf_imr_mpc1",
    "naf_imr_mpc1_tau",
    "naf_imr_ensemble",
    "td3_imr",
    # learned local models (benchmarks/learned_models.py)
    "naf_imr_tvlg",
    "naf_ilqg0.5",
    "naf_imr_tvlg_ilqg0.5",
    "naf_imr_tvlg_tau",
    "naf_imr_tvlg_ilqg0.5_tau",
    "naf_imr_ensemble_tau",
    # shorter imagination rollouts from the TVLG model (benchmarks/results/learned_models.md: l = 10 recovers too little)
    "naf_imr_tvlg_tau_l1",
    "naf_imr_tvlg_tau_l3",
    # TVLG imagination switched off after 30 real episodes (the paper's practice on its gripper task)
    "naf_imr_tvlg_tau_stop30",
    # the NN ensemble with the fixes of benchmarks/model_error.py's diagnosis
    "naf_imr_ensemble_known",
    "naf_imr_ensemble_guard",
    "naf_imr_ensemble_known_guard",
    "naf_imr_ensemble_known_guard_tau",
    "naf_imr_ensemble_known_tau",
    "naf_imr_ensemble_tau_l3",
    "naf_imr_ensemble_known_tau_l3",
    "naf_imr_ensemble_known_mean_tau_l3",
    "naf_imr_ensemble_known_mean_tau",
    "naf_imr_ensemble_known_mean_tau_l3_stop40",
    "naf_imr_ensemble_known_mean_tau_l3_fresh",
    "naf_imr_ensemble_known_mean_tau_l3_from4000",
    "naf_imr_ensemble_known_mean_tau_l3_dis0.05",
    "naf_imr_ensemble_known_mean_tau_l5_dis0.05",
    # TVLG rollouts cut where they leave the fitted data (TVLGModel.disagreement, benchmarks/results/tvlg_fit_Peg-v0.md),
    # with the mean prediction (_mean: TVLGModel(imagination_noise=False))
    "naf_imr_tvlg_mean_tau_l3",
    "naf_imr_tvlg_mean_tau_l3_dis1.5",
    "naf_imr_tvlg_mean_tau_l3_dis1.2",
    # Algorithm 2 with iLQG-0.5 on the TVLG fits, the stronger prior (n0 = 10: tvlg_fit's best), rollouts from the
    # states of the iLQG episodes only (_cstarts: the paper's low-variance data, where the time-varying fit is valid)
    "naf_ilqg0.5_prior10",
    "naf_imr_tvlg_ilqg0.5_mean_tau_l3_prior10",
    "naf_imr_tvlg_ilqg0.5_mean_tau_l3_prior10_cstarts",
    # _fitexp: KL-iLQG expands the quadratic reward fit, imagination uses the env's reward (TVLGModel(expansion_reward=
    # "fit"): Peg's exact reward made its iLQG-0.5 episodes worse, benchmarks/results/learned_models_peg_reward.md)
    # the TVLG model used for deviations from the recorded trajectory (_anchor: TVLGModel(anchored_imagination=True))
    "naf_imr_tvlg_anchor_tau",
    "naf_imr_tvlg_anchor_tau_l5",
    "naf_imr_tvlg_anchor_tau_l3",
    "naf_imr_tvlg_ilqg0.5_anchor_tau_l5",
    "naf_imr_tvlg_ilqg0.5_anchor_tau_l5_fitexp",
    "naf_imr_tvlg_ilqg0.5_anchor_tau_l3_fitexp",
    "naf_imr_tvlg_ilqg0.5_anchor_tau_l1_fitexp",
    # l = 1 from the replay's starts isolates the action response: an anchored step is x'_real + B_t (u - u_real), the
    # true model's is the simulator's step from the recorded state; the two rows differ only by the fit's B_t
    "naf_imr_tau_l1",
    "naf_imr_tvlg_anchor_tau_l1",
    # the same with the prior's n0 = 1e4 on the last 40 episodes (_store<N>): about one linear model, whose action
    # response is closer to the simulator's (relative error 0.30 against 0.43, benchmarks/results/tvlg_fit_Peg-v0.md)
    "naf_imr_tvlg_anchor_tau_l1_prior10000_store40",
    "naf_imr_tvlg_ilqg0.5_anchor_tau_l5_fitexp_prior10000_store40",
    "naf_ilqg0.5_fitexp",
    # anchored at the true model's rollout length on Peg (l = 10 gave its 0.50x; l = 1 0.88x)
    "naf_imr_tvlg_ilqg0.5_anchor_tau_l10_fitexp",
    # the paper's switch-off (gripper: after 130 episodes): anchored l = 5 with iLQG-0.5 led plain NAF up to 3000 real
    # steps on Peg and then levelled off below it (learned_models_anchor); _stop15 ends imagination after 15 of the
    # algorithm's episodes (about 3000 real steps with the iLQG-x episodes)
    "naf_imr_tvlg_ilqg0.5_anchor_tau_l5_fitexp_stop15",
    "naf_imr_tvlg_ilqg0.5_mean_tau_l3_fitexp",
    "naf_imr_tvlg_ilqg0.5_mean_tau_l3_cstarts_fitexp",
    # what caps the anchored l = 5 + iLQG-0.5 row near 100 on CartpoleSwingup (learned_models_anchor_cartpole_8k): the
    # same schedule with the simulator's rollouts (the TVLG model's ceiling at l = 5, with the same iLQG-0.5 episodes),
    # the simulator at l = 5 without them, and the anchored rows' imagined store kept to one refit period's rows (_fresh)
    "naf_imr_ilqg0.5_tau_l5_fitexp",
    "naf_imr_tau_l5",
    "naf_imr_tvlg_ilqg0.5_anchor_tau_l5_fitexp_fresh",
    # the anchored form on the NN ensemble, whose action response is 4 times closer to the simulator's than the TVLG
    # fit's on CartpoleSwingup (relative errors 0.28 and 1.16, benchmarks/results/tvlg_fit_CartpoleSwingup-v0.md),
    # with and without iLQG-0.5
    "naf_imr_ensemble_known_anchor_tau_l5",
    "naf_imr_ensemble_known_anchor_ilqg0.5_tau_l5_fitexp",
)
LABELS = {
    "naf": "NAF",
    "naf_mpc0.5": "NAF + MPC-0.5",
    "naf_imr": "NAF + ImR (true)",
    "naf_imr_tau": "NAF + ImR (true), target rate per real step",
    "naf_imr_tau_l1": "NAF + ImR (true, l = 1), target rate per real step",
    "naf_imr_tvlg_anchor_tau_l1": "NAF + ImR (TVLG anchored on the real trajectory, l = 1), target rate per real step",
    "naf_imr_tvlg_anchor_tau_l1_prior10000_store40": "NAF + ImR (TVLG anchored on the real trajectory, l = 1, prior n0 "
    "= 1e4, fitted on the last 40 episodes), target rate per real step",
    "naf_imr_tvlg_ilqg0.5_anchor_tau_l10_fitexp": "NAF + ImR + iLQG-0.5 (TVLG anchored on the real trajectory, l = 10, "
    "iLQG on the quadratic reward fit), target rate per real step",
    "naf_imr_tvlg_ilqg0.5_anchor_tau_l5_fitexp_stop15": "NAF + ImR + iLQG-0.5 (TVLG anchored on the real trajectory, l = "
    "5, iLQG on the quadratic reward fit, off after 15 of NAF's episodes), target rate per real step",
    "naf_imr_tvlg_ilqg0.5_anchor_tau_l5_fitexp_prior10000_store40": "NAF + ImR + iLQG-0.5 (TVLG anchored on the real "
    "trajectory, l = 5, iLQG on the quadratic reward fit, prior n0 = 1e4, fitted on the last 40 episodes), target rate "
    "per real step",
    "naf_imr_mpc0.5": "NAF + ImR (true) + MPC-0.5",
    "naf_imr_mpc0.5_tau": "NAF + ImR (true) + MPC-0.5, target rate per real step",
    "naf_imr_mpc1": "NAF + ImR (true) + MPC-1",
    "naf_imr_mpc1_tau": "NAF + ImR (true) + MPC-1, target rate per real step",
    "naf_imr_ensemble": "NAF + ImR (ensemble; fitted before b06c1f0, the constant target in its loss)",
    "td3_imr": "TD3 + ImR (true)",
    "naf_imr_ilqg0.5_tau_l5_fitexp": "NAF + ImR (true, l = 5) + iLQG-0.5 (TVLG, iLQG on the quadratic reward fit), "
    "target rate per real step",
    "naf_imr_tau_l5": "NAF + ImR (true, l = 5), target rate per real step",
    "naf_imr_tvlg_ilqg0.5_anchor_tau_l5_fitexp_fresh": "NAF + ImR + iLQG-0.5 (TVLG anchored on the real trajectory, l = 5, "
    "iLQG on the quadratic reward fit, imagined store of one refit period), target rate per real step",
    "naf_imr_ensemble_known_anchor_tau_l5": "NAF + ImR (ensemble anchored on the real trajectory, known reward, l = 5), "
    "target rate per real step",
    "naf_imr_ensemble_known_anchor_ilqg0.5_tau_l5_fitexp": "NAF + ImR (ensemble anchored on the real trajectory, known "
    "reward, l = 5) + iLQG-0.5 (TVLG, iLQG on the quadratic reward fit), target rate per real step",
    "naf_imr_tvlg": "NAF + ImR (TVLG)",
    "naf_ilqg0.5": "NAF + iLQG-0.5 (TVLG)",
    "naf_imr_tvlg_ilqg0.5": "NAF + ImR + iLQG-0.5 (TVLG)",
    "naf_imr_tvlg_tau": "NAF + ImR (TVLG), target rate per real step",
    "naf_imr_tvlg_ilqg0.5_tau": "NAF + ImR + iLQG-0.5 (TVLG), target rate per real step",
    "naf_imr_ensemble_tau": "NAF + ImR (ensemble; fitted before b06c1f0), target rate per real step",
    "naf_imr_tvlg_tau_l1": "NAF + ImR (TVLG, l = 1), target rate per real step",
    "naf_imr_tvlg_tau_l3": "NAF + ImR (TVLG, l = 3), target rate per real step",
    "naf_imr_tvlg_tau_stop30": "NAF + ImR (TVLG, off after 30 episodes), target rate per real step",
    "naf_imr_ensemble_known": "NAF + ImR (ensemble, known reward)",
    "naf_imr_ensemble_guard": "NAF + ImR (ensemble, refit validation)",
    "naf_imr_ensemble_known_guard": "NAF + ImR (ensemble, known reward, refit validation)",
    "naf_imr_ensemble_known_guard_tau": "NAF + ImR (ensemble, known reward, refit validation), target rate per real step",
    "naf_imr_ensemble_known_tau": "NAF + ImR (ensemble, known reward), target rate per real step",
    "naf_imr_ensemble_tau_l3": "NAF + ImR (ensemble, l = 3), target rate per real step",
    "naf_imr_ensemble_known_tau_l3": "NAF + ImR (ensemble, known reward, l = 3), target rate per real step",
    "naf_imr_ensemble_known_mean_tau_l3": "NAF + ImR (ensemble mean, known reward, l = 3), target rate per real step",
    "naf_imr_ensemble_known_mean_tau": "NAF + ImR (ensemble mean, known reward), target rate per real step",
    "naf_imr_ensemble_known_mean_tau_l3_stop40": "NAF + ImR (ensemble mean, known reward, l = 3, off after 40 episodes), "
    "target rate per real step",
    "naf_imr_ensemble_known_mean_tau_l3_fresh": "NAF + ImR (ensemble mean, known reward, l = 3, imagined store of one refit "
    "period), target rate per real step",
    "naf_imr_ensemble_known_mean_tau_l3_from4000": "NAF + ImR (ensemble mean, known reward, l = 3, from 4000 real steps), "
    "target rate per real step",
    "naf_imr_ensemble_known_mean_tau_l3_dis0.05": "NAF + ImR (ensemble mean, known reward, l = 3, rollouts cut where the "
    "elites disagree by more than 0.05), target rate per real step",
    "naf_imr_ensemble_known_mean_tau_l5_dis0.05": "NAF + ImR (ensemble mean, known reward, l = 5, rollouts cut where the "
    "elites disagree by more than 0.05), target rate per real step",
    "naf_imr_tvlg_mean_tau_l3": "NAF + ImR (TVLG mean, l = 3), target rate per real step",
    "naf_imr_tvlg_mean_tau_l3_dis1.5": "NAF + ImR (TVLG mean, l = 3, rollouts cut at input distance 1.5), target rate "
    "per real step",
    "naf_imr_tvlg_mean_tau_l3_dis1.2": "NAF + ImR (TVLG mean, l = 3, rollouts cut at input distance 1.2), target rate "
    "per real step",
    "naf_imr_tvlg_anchor_tau": "NAF + ImR (TVLG anchored on the real trajectory), target rate per real step",
    "naf_imr_tvlg_anchor_tau_l5": "NAF + ImR (TVLG anchored on the real trajectory, l = 5), target rate per real step",
    "naf_imr_tvlg_anchor_tau_l3": "NAF + ImR (TVLG anchored on the real trajectory, l = 3), target rate per real step",
    "naf_imr_tvlg_ilqg0.5_anchor_tau_l5": "NAF + ImR + iLQG-0.5 (TVLG anchored on the real trajectory, l = 5), target "
    "rate per real step",
    "naf_imr_tvlg_ilqg0.5_anchor_tau_l5_fitexp": "NAF + ImR + iLQG-0.5 (TVLG anchored on the real trajectory, l = 5, "
    "iLQG on the quadratic reward fit), target rate per real step",
    "naf_imr_tvlg_ilqg0.5_anchor_tau_l3_fitexp": "NAF + ImR + iLQG-0.5 (TVLG anchored on the real trajectory, l = 3, "
    "iLQG on the quadratic reward fit), target rate per real step",
    "naf_imr_tvlg_ilqg0.5_anchor_tau_l1_fitexp": "NAF + ImR + iLQG-0.5 (TVLG anchored on the real trajectory, l = 1, "
    "iLQG on the quadratic reward fit), target rate per real step",
    "naf_ilqg0.5_prior10": "NAF + iLQG-0.5 (TVLG, prior n0 = 10)",
    "naf_ilqg0.5_fitexp": "NAF + iLQG-0.5 (TVLG, iLQG on the quadratic reward fit)",
    "naf_imr_tvlg_ilqg0.5_mean_tau_l3_fitexp": "NAF + ImR + iLQG-0.5 (TVLG mean, l = 3, iLQG on the quadratic reward "
    "fit), target rate per real step",
    "naf_imr_tvlg_ilqg0.5_mean_tau_l3_cstarts_fitexp": "NAF + ImR + iLQG-0.5 (TVLG mean, l = 3, rollouts from the iLQG "
    "episodes' states only, iLQG on the quadratic reward fit), target rate per real step",
    "naf_imr_tvlg_ilqg0.5_mean_tau_l3_prior10": "NAF + ImR + iLQG-0.5 (TVLG mean, prior n0 = 10, l = 3), target rate "
    "per real step",
    "naf_imr_tvlg_ilqg0.5_mean_tau_l3_prior10_cstarts": "NAF + ImR + iLQG-0.5 (TVLG mean, prior n0 = 10, l = 3, "
    "rollouts from the iLQG episodes' states only), target rate per real step",
}


def _numbered_part(variant: str, prefix: str) -> int | None:
    """:return: N of the variant's ``_<prefix><N>`` part, or None"""
    for part in variant.split("_")[1:]:
        if part.startswith(prefix) and part[len(prefix) :].isdigit():
            return int(part[len(prefix) :])
    return None


def rollout_length(variant: str, default: int) -> int:
    """:return: the variant's imagination rollout length l: its ``_l<N>`` part, else ``default`` (--rollout-length)"""
    length = _numbered_part(variant, "l")
    return default if length is None else length


def imagination_stop(variant: str) -> int | None:
    """:return: the real episodes after which the variant stops imagining (its ``_stop<N>`` part), or None"""
    return _numbered_part(variant, "stop")


def parse(variant: str) -> tuple[str, str | None, float, float]:
    """
    :return: (algo, imagination dynamics or None, MPC fraction, iLQG fraction): ``<algo>[_imr[_ensemble|_tvlg]]``
        ``[_mpc<x>][_ilqg<x>][_tau][_l<N>][_stop<N>]`` (:func:`rollout_length`, :func:`imagination_stop`)
    """
    algo = variant.split("_")[0]
    dynamics = None
    if "_imr" in variant:
        dynamics = "ensemble" if "_ensemble" in variant else "tvlg" if "_tvlg" in variant else "true"
    mpc = float(variant.split("_mpc")[1].split("_")[0]) if "_mpc" in variant else 0.0
    ilqg = float(variant.split("_ilqg")[1].split("_")[0]) if "_ilqg" in variant else 0.0
    return algo, dynamics, mpc, ilqg


def run_path(run_dir: str, env_id: str, variant: str, seed: int) -> str:
    return os.path.join(run_dir, f"{env_id.replace('/', '_')}_{variant}_seed{seed}.csv")


def run_one(env_id: str, variant: str, seed: int, samples: int, args: argparse.Namespace, path: str) -> str:
    """One run of ``variant``: evaluated every ``args.eval_every`` real samples until ``samples``; rows to ``path``."""
    import gymnasium as gym
    import torch as th

    from sb3_naf.callbacks import ImaginationRolloutCallback, LearnedILQGCallback, MPCEpisodeCallback
    from sb3_naf.common.buffers import paper_schedule
    from sb3_naf.dynamics import EnsembleModel, TVLGModel

    th.set_num_threads(1)
    if os.path.exists(path):
        return path  # resume: finished earlier
    algo, dynamics, fraction, ilqg_fraction = parse(variant)
    tau = 0.005 if "tau" in variant.split("_") else None  # NAF's and TD3's default tau
    length = rollout_length(variant, args.rollout_length)
    # _fresh: an imagined store of the rows one refit period makes (l rollouts of l steps every l real steps, refits
    # every 1000): rows of an earlier, worse fit of the model are overwritten instead of sampled for the whole run
    store = {"imagined_buffer_size": 1000 * length} if "fresh" in variant.split("_") else {}
    overrides = paper_schedule(1, length, tau=tau, **store) if dynamics else {}
    experiment = build_experiment(algo, env_id, seed, **overrides)
    model = experiment.model
    callbacks: list[Any] = list(experiment.callbacks)  # the file's callback: entries (none in the packaged files)
    mpc: Any = None
    tvlg = None
    if dynamics == "tvlg" or ilqg_fraction > 0:
        # Algorithm 2 with learned local models: TVLG refits on the last 10 real episodes every 5, a KL-iLQG step per
        # refit and iLQG-x episodes (counted as real samples, like MPC's)
        # _prior<N>: the prior's pseudo-samples n0 (TVLGModel's default: 1)
        tvlg = TVLGModel.from_env(
            gym.make(env_id),
            imagination_noise="mean" not in variant.split("_"),
            # _anchor: imagined steps are the real trajectory plus the linear model's deviation
            anchored_imagination="anchor" in variant.split("_"),
            prior_strength=float(_numbered_part(variant, "prior") or 1),
            expansion_reward="fit" if "fitexp" in variant.split("_") else "reward_fn",
        )
        # _store<N>: fitted on the last N episodes (default 10)
        store_episodes = _numbered_part(variant, "store") or 10
        mpc = LearnedILQGCallback(tvlg, ilqg_fraction=ilqg_fraction, refit_every=5, store_episodes=store_episodes)
        callbacks.append(mpc)
    if fraction > 0:
        mpc = MPCEpisodeCallback(fraction, benchmark_mpc_factory())
        callbacks.append(mpc)
    imagination = None
    if dynamics is not None:
        parts = variant.split("_")
        model_arg: Any = {"true": "true", "tvlg": tvlg}.get(dynamics) or EnsembleModel.from_env(
            gym.make(env_id),
            reward_fn="known" if "known" in parts else None,
            deterministic="mean" in parts,
            # _anchor: the recorded continuation plus the elite mean's predicted difference (sb3_naf.dynamics.anchored)
            anchored_imagination="anchor" in parts,
        )
        # _from<N>: no rollout before N real steps (the model is still refitted), then one batch every l steps
        begin = _numbered_part(variant, "from") or 0
        imagination = ImaginationRolloutCallback(
            model_arg,
            rollout_length=length,
            n_rollouts=length,
            rollout_freq=(lambda t: length if t >= begin else 10**9) if begin else length,
            stop_after_episodes=imagination_stop(variant),
            max_validation_error=VALIDATION_BOUND if "guard" in parts else None,
            # _dis<x>: each rollout ends before its first step where the model's disagreement exceeds x (the elites'
            # spread; the TVLG model's input distance)
            max_disagreement=next((float(p[3:]) for p in parts if p.startswith("dis") and p[3:]), None),
            # _cstarts: rollouts start only from the states of the controller's (iLQG's / MPC's) episodes
            controller_starts=mpc if "cstarts" in parts else None,
            agent_starts="cstarts" not in parts,
        )
        callbacks.append(imagination)
    eval_env = make_eval_env(experiment, seed + 20_000)
    rows: list[dict[str, Any]] = []
    start = time.perf_counter()
    reeval_episodes = int(getattr(args, "reeval_episodes", 0))
    #: the best evaluation's policy so far (its samples, return and a copy of the parameters), re-evaluated at the end
    best: dict[str, Any] = {"eval_mean": -np.inf}

    def record(model: Any, n_samples: int) -> None:
        mean, std = evaluate(model, eval_env, args.eval_episodes)
        if reeval_episodes and mean > best["eval_mean"]:
            best.update(samples=n_samples, eval_mean=float(mean), snapshot=policy_snapshot(model))
        rows.append(
            {
                "samples": n_samples,
                "agent_timesteps": model.num_timesteps - (mpc.n_mpc_timesteps if mpc and mpc.mpc_only else 0),
                "mpc_timesteps": mpc.n_mpc_timesteps if mpc else 0,
                "imagined": imagination.n_transitions if imagination else 0,
                "eval_mean": float(mean),
                "eval_std": float(std),
                "wall_s": time.perf_counter() - start,
                # the learned model's refits: the ensemble's (the imagination callback's), TVLG's (LearnedILQGCallback's)
                "fit_s": (imagination.fit_seconds if imagination else 0.0) + float(getattr(mpc, "fit_seconds", 0.0)),
            }
        )
        print(f"{env_id} {variant} seed {seed}: {rows[-1]}", flush=True)

    def real_samples(model: Any) -> int:
        return mpc.total_timesteps if mpc is not None else model.num_timesteps

    callbacks.append(budget_evaluation(real_samples, samples, args.eval_every, record))
    model.learn(samples, callback=callbacks)
    fields = list(FIELDS)
    if reeval_episodes:
        # the run's re-evaluation, in its last row (NaN in the others): the runner carries one file per run
        reeval = {f"reeval_{k}": v for k, v in reevaluate(experiment, model, best, seed, reeval_episodes).items()}
        fields += list(reeval)
        for row in rows:
            row.update({k: float("nan") for k in reeval})
        rows[-1].update(reeval)
    tmp = path + ".tmp"
    with open(tmp, "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)
    os.replace(tmp, path)
    return path


def policy_snapshot(model: Any) -> dict[str, Any]:
    """:return: a copy of what the greedy policy's actions depend on: the policy's parameters, the normalisation"""
    import copy

    vec_normalize = model.get_vec_normalize_env()
    return {
        "policy": copy.deepcopy(model.policy.state_dict()),
        "obs_rms": copy.deepcopy(vec_normalize.obs_rms) if vec_normalize is not None else None,
    }


def restore_policy(model: Any, snapshot: dict[str, Any]) -> None:
    """Puts a :func:`policy_snapshot` back into ``model``."""
    model.policy.load_state_dict(snapshot["policy"])
    if snapshot["obs_rms"] is not None:
        model.get_vec_normalize_env().obs_rms = snapshot["obs_rms"]


def reevaluate(experiment: Any, model: Any, best: dict[str, Any], seed: int, n_episodes: int) -> dict[str, Any]:
    """
    The final policy and the best evaluation's policy, each on the same ``n_episodes`` fresh episodes (an eval env
    seeded ``seed + 30_000``, apart from the learning evaluations' starts): issue 19's collapse rule compares a seed's
    final return with its best, and a best picked as the largest of many 10-episode means is biased upwards by about
    the noise of one such mean (benchmarks/results/acceleration.md). Re-evaluated, both are unbiased.

    :return: ``{"episodes", "best_samples", "best_eval_mean", "best_mean", "best_se", "final_mean", "final_se",
        "drop_mean", "drop_se"}`` (``drop``: best minus final per paired episode; se: standard errors over episodes)
    """
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.vec_env import sync_envs_normalization

    def returns() -> np.ndarray:
        env = make_eval_env(experiment, seed + 30_000)
        if model.get_env() is not None:
            sync_envs_normalization(model.get_env(), env)
        episode_returns, _ = evaluate_policy(
            model, env, n_eval_episodes=n_episodes, deterministic=True, return_episode_rewards=True
        )
        env.close()
        return np.asarray(episode_returns, dtype=np.float64)

    final = returns()
    final_snapshot = policy_snapshot(model)
    restore_policy(model, best["snapshot"])
    best_returns = returns()
    restore_policy(model, final_snapshot)
    # a vectorised eval env finishes its episodes in env order; with one env the two lists are paired by start
    drop = best_returns - final
    return {
        "episodes": n_episodes,
        "best_samples": int(best["samples"]),
        "best_eval_mean": float(best["eval_mean"]),
        "best_mean": float(best_returns.mean()),
        "best_se": float(best_returns.std(ddof=1) / np.sqrt(n_episodes)),
        "final_mean": float(final.mean()),
        "final_se": float(final.std(ddof=1) / np.sqrt(n_episodes)),
        "drop_mean": float(drop.mean()),
        "drop_se": float(drop.std(ddof=1) / np.sqrt(n_episodes)),
    }


def imagination_speed(env_id: str, n_starts: int, length: int, repeats: int) -> dict[str, Any]:
    """
    Imagined transitions per second with the true model (``MujocoModel.imagine``, the rollout policy a fixed table of
    random actions) against raw ``mujoco.rollout`` of the same start states and the same actions, one thread.
    """
    import gymnasium as gym
    import mujoco
    from mujoco import rollout as mj_rollout

    from sb3_naf.dynamics import ImaginationStarts, MujocoModel

    env = gym.make(env_id)
    model = MujocoModel(env, require_reward=False)
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=0)
    observations, records, previous, actions = [], [], [], []
    last = model.record_state(env)
    for _ in range(n_starts):
        action = rng.uniform(env.action_space.low, env.action_space.high).astype(np.float32)
        obs, _, term, trunc, _ = env.step(action)
        if term or trunc:
            obs, _ = env.reset()
            last = model.record_state(env)
            continue
        observations.append(obs), records.append(model.record_state(env)), previous.append(last), actions.append(action)
        last = records[-1]
    m = len(observations)
    starts = ImaginationStarts(
        np.array(observations),
        np.ones(m, dtype=int),
        np.array(records),
        np.array(previous),
        np.array(actions),
        np.zeros(m, bool),
    )
    table = rng.uniform(env.action_space.low, env.action_space.high, size=(length, m, model.action_dim)).astype(np.float32)

    def policy_for() -> Any:
        calls = [0]

        def policy(o: np.ndarray, idx: np.ndarray) -> np.ndarray:
            calls[0] += 1
            return table[calls[0] - 1, idx]

        return policy

    full = model._full_states(np.array(records))
    controls = np.repeat(np.transpose(table, (1, 0, 2)).astype(np.float64), model.frame_skip, axis=1)
    data = mujoco.MjData(model.model)
    rollouts = model.imagine(starts, policy_for(), length)  # warm-up of both (private env, MjDatas)
    mj_rollout.rollout(model.model, data, full, controls)
    n_transitions = int(rollouts.valid.sum())
    # interleaved: each repeat times both paths back to back, and the ratio is the median over repeats, so a change of
    # the machine's load between the two does not move it (sequential timing on a shared machine: 0.33 to 1.15 on
    # HalfCheetah-v5 for the same code)
    imagined, raw = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        model.imagine(starts, policy_for(), length)
        imagined.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        mj_rollout.rollout(model.model, data, full, controls)
        raw.append(time.perf_counter() - t0)
    imagined_s, raw_s = float(np.median(imagined)), float(np.median(raw))
    ratio = float(np.median([(n_transitions / i) / (m * length / r) for i, r in zip(imagined, raw, strict=True)]))
    from sb3_naf.dynamics.env_steps import exact_step_function, replica_reads_state_only

    replica = exact_step_function(env.unwrapped)
    if hasattr(env.unwrapped, "observation_from_state"):
        path = "batched (state functions)"
    elif replica is not None and replica_reads_state_only(env.unwrapped):
        path = "the recorded state, batched replica of step (mj_step per rollout)"
    elif replica is not None:
        path = "exact replay, batched replica of step (mj_step per rollout)"
    else:
        path = "exact replay, the env's own step per rollout"
    return {
        "env": env_id,
        "path": path,
        "starts": m,
        "length": length,
        "imagined_per_s": n_transitions / imagined_s,
        "raw_rollout_per_s": m * length / raw_s,
        "ratio": ratio,
        "repeats": repeats,
    }


def load_runs(run_dir: str, env_id: str, variants: list[str], seeds: list[int]) -> dict[str, list[list[dict]]]:
    runs: dict[str, list[list[dict]]] = {}
    for variant in variants:
        for seed in seeds:
            path = run_path(run_dir, env_id, variant, seed)
            if os.path.exists(path):
                with open(path) as file:
                    rows = [{k: float(v) for k, v in row.items()} for row in csv.DictReader(file)]
                if rows:
                    runs.setdefault(variant, []).append(rows)
    return runs


def reevaluations(seed_runs: list[list[dict]]) -> list[dict[str, float]] | None:
    """
    :param seed_runs: a variant's runs (:func:`load_runs`)
    :return: each run's re-evaluation (:func:`reevaluate`, the ``reeval_`` columns of its last row), or None unless
        every run has one
    """
    found = [{k[len("reeval_") :]: v for k, v in rows[-1].items() if k.startswith("reeval_")} for rows in seed_runs]
    return found if found and all(r and np.isfinite(r.get("best_mean", np.nan)) for r in found) else None


def first_reaching(rows: list[dict], threshold: float) -> float:
    """Real samples at the first evaluation with a return >= threshold (nan if none)."""
    return next((row["samples"] for row in rows if row["eval_mean"] >= threshold), float("nan"))


def reach_cell(episodes: np.ndarray) -> str:
    """'k/n, median e': how many seeds reached a threshold and their median episodes."""
    reached = episodes[np.isfinite(episodes)]
    return f"{len(reached)}/{len(episodes)}" + (f", median {np.median(reached):.0f}" if len(reached) else "")


def reeval_cell(reeval: list[dict[str, Any]] | None) -> str:
    """:return: 'best / final (drop ± se)' of each seed's re-evaluation, or '' without them"""
    if not reeval:
        return ""
    return "; ".join(
        f"{r['best_mean']:.2f} / {r['final_mean']:.2f} ({r['drop_mean']:+.2f} ± {r['drop_se']:.2f})" for r in reeval
    )


def within_5_percent(value: float) -> float:
    """The return 5% short of ``value`` (returns may be negative)."""
    return value - 0.05 * abs(value)


def aggregate(args: argparse.Namespace, run_dir: str, speed: list[dict[str, Any]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = load_runs(run_dir, args.env, args.variants, args.seeds)
    episode_length = args.episode_length
    base = runs.get("naf")
    naf_threshold = within_5_percent(float(np.mean([max(r["eval_mean"] for r in rows) for rows in base]))) if base else np.nan
    naf_episodes = (
        float(np.nanmedian([first_reaching(rows, naf_threshold) for rows in base])) / episode_length if base else np.nan
    )
    # issue 19's collapse rule: a seed whose final evaluation is below its own best by more than the spread (max - min)
    # of plain NAF's seeds' best returns
    naf_bests = [max(r["eval_mean"] for r in rows) for rows in base] if base else []
    naf_spread = float(np.ptp(naf_bests)) if naf_bests else np.nan
    # the same rule on the re-evaluated best and final policies (--reeval-episodes), where every run has them
    naf_reeval = reevaluations(base) if base else None
    naf_spread_reeval = float(np.ptp([r["best_mean"] for r in naf_reeval])) if naf_reeval else np.nan
    table, records = [], []
    fig, ax = plt.subplots(figsize=(8, 4.8))
    # more rows than the default cycle's 10 colours gave two rows one colour: tab20 and two line styles tell them apart
    ax.set_prop_cycle(color=[plt.get_cmap("tab20")(i % 20) for i in range(40)], linestyle=["-", "--"] * 20)
    for variant in [v for v in args.variants if v in runs]:
        seed_runs = runs[variant]
        bests = np.array([max(row["eval_mean"] for row in rows) for rows in seed_runs])
        to_own = np.array([first_reaching(rows, within_5_percent(best)) for rows, best in zip(seed_runs, bests, strict=True)])
        to_naf = np.array([first_reaching(rows, naf_threshold) for rows in seed_runs])
        per_step = [rows[-1]["wall_s"] / rows[-1]["samples"] for rows in seed_runs]
        finals = np.array([rows[-1]["eval_mean"] for rows in seed_runs])
        collapsed = int(np.sum(bests - finals > naf_spread)) if np.isfinite(naf_spread) else None
        reeval = reevaluations(seed_runs)
        drops = np.array([r["best_mean"] - r["final_mean"] for r in reeval]) if reeval else None
        collapsed_reeval = (
            int(np.sum(drops > naf_spread_reeval)) if drops is not None and np.isfinite(naf_spread_reeval) else None
        )
        fit_s = [rows[-1].get("fit_s", np.nan) for rows in seed_runs]
        if ("_tvlg" in variant or "_ilqg" in variant) and not any(f > 0 for f in fit_s):
            fit_s = [np.nan]  # TVLG runs recorded before the TVLG fits were timed (they show 0): blank
        reached = to_naf[np.isfinite(to_naf)]
        to_fixed = (
            np.array([first_reaching(rows, args.threshold) for rows in seed_runs]) if args.threshold is not None else None
        )
        median_to_naf = float(np.median(reached)) / episode_length if len(reached) == len(to_naf) else float("nan")
        record = {
            "variant": variant,
            "seeds": len(seed_runs),
            "samples": int(seed_runs[0][-1]["samples"]),
            "best_mean": float(bests.mean()),
            "best_std": float(bests.std()),
            "episodes_to_5pct_of_own_best": (to_own / episode_length).tolist(),
            "episodes_to_naf_threshold": (to_naf / episode_length).tolist(),
            "median_episodes_to_naf_threshold": median_to_naf,
            "ratio_to_naf_episodes": median_to_naf / naf_episodes if base else None,
            "wall_ms_per_real_step": 1000 * float(np.mean(per_step)),
            "final": finals.tolist(),
            "collapsed_seeds": collapsed,
            "reevaluation": reeval,
            "collapsed_seeds_reevaluated": collapsed_reeval,
            "model_fit_s_per_run": float(np.mean(fit_s)),
            "imagined_per_run": float(np.mean([rows[-1]["imagined"] for rows in seed_runs])),
            "mpc_steps_per_run": float(np.mean([rows[-1]["mpc_timesteps"] for rows in seed_runs])),
        }
        if to_fixed is not None:
            record["episodes_to_threshold"] = (to_fixed / episode_length).tolist()
        records.append(record)
        table.append(
            [
                LABELS.get(variant, variant),
                len(seed_runs),
                record["samples"],
                f"{bests.mean():.2f} ± {bests.std():.2f}",
                " / ".join(f"{v:.1f}" for v in finals),
                "" if collapsed is None else f"{collapsed}/{len(seed_runs)}",
                reeval_cell(reeval),
                "" if collapsed_reeval is None else f"{collapsed_reeval}/{len(seed_runs)}",
                f"{np.nanmedian(to_own) / episode_length:.0f}",
                f"{len(reached)}/{len(to_naf)}"
                + (f", median {np.median(reached) / episode_length:.0f}" if len(reached) else ""),
                f"{record['ratio_to_naf_episodes']:.2f}" if base and np.isfinite(median_to_naf) else "",
                *([reach_cell(to_fixed / episode_length)] if to_fixed is not None else []),
                f"{record['wall_ms_per_real_step']:.1f}",
                "" if not np.isfinite(record["model_fit_s_per_run"]) else f"{record['model_fit_s_per_run']:.0f}",
                f"{record['imagined_per_run']:.0f}",
            ]
        )
        n = min(len(rows) for rows in seed_runs)
        x = np.array([row["samples"] for row in seed_runs[0][:n]]) / episode_length
        curves = np.array([[row["eval_mean"] for row in rows[:n]] for rows in seed_runs])
        ax.plot(x, curves.mean(axis=0), label=LABELS.get(variant, variant))
        ax.fill_between(x, curves.mean(axis=0) - curves.std(axis=0), curves.mean(axis=0) + curves.std(axis=0), alpha=0.15)
    if base:
        ax.axhline(naf_threshold, color="grey", lw=0.8, ls="--", label="plain NAF: within 5% of its best")
    ax.set_xlabel(f"real episodes ({episode_length} steps; the algorithm's + MPC's)")
    ax.set_ylabel(f"evaluation return ({args.eval_episodes} episodes), mean ± std over seeds")
    ax.set_title(f"{args.env}: model-based acceleration")
    # below the axes: with a dozen rows a legend inside covered the curves
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(0.0, -0.14), ncol=1, frameon=False)
    out = os.path.join(args.out, args.tag)
    fig.savefig(out + ".png", dpi=110, bbox_inches="tight")
    header = [
        "run",
        "seeds",
        "real samples",
        "best return",
        "final returns",
        "collapsed seeds",
        "re-evaluated best / final (drop ± se), per seed",
        "collapsed seeds, re-evaluated",
        "episodes to 5% of own best (median)",
        "reached plain NAF's threshold (episodes)",
        "episodes / plain NAF's",
        *([f"reached {args.threshold:g} (episodes)"] if args.threshold is not None else []),
        "wall ms per real step",
        "model fit s per run",
        "imagined transitions",
    ]
    speed_header = ["env", "path", "starts x length", "imagined transitions/s", "raw mujoco.rollout transitions/s", "ratio"]
    speed_rows = [
        [
            s["env"],
            s["path"],
            f"{s['starts']} x {s['length']}",
            f"{s['imagined_per_s']:.0f}",
            f"{s['raw_rollout_per_s']:.0f}",
            f"{s['ratio']:.2f}",
        ]
        for s in speed
    ]
    meta = metadata()
    meta["machine"]["workers"] = args.jobs
    settings = {k: v for k, v in vars(args).items() if k != "aggregate_only"}
    write_json(
        out + ".json", {"meta": meta, "settings": settings, "results": records, "speed": speed, "naf_threshold": naf_threshold}
    )
    with open(out + ".csv", "w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(header)
        writer.writerows(table)
    with open(out + ".md", "w") as file:
        file.write(f"# Model-based acceleration on {args.env} (the paper's Table 2 form)\n\n{meta_markdown(meta)}\n\n")
        file.write(
            f"Real samples per run: {args.samples} (plain NAF and NAF + MPC-0.5: {args.baseline_samples}); every real "
            f"step is counted, MPC's included. ImR: l = {args.rollout_length}, {args.rollout_length} rollouts every "
            f"{args.rollout_length} real steps from the last 5 real episodes, Algorithm 2's schedule (per env step 1 "
            f"update on a real and {args.rollout_length} on imagined minibatches). The greedy policy is evaluated every "
            f"{args.eval_every} real samples on {args.eval_episodes} episodes. 'episodes to 5% of own best': Table 2's "
            f"second row; 'plain NAF's threshold': within 5% of plain NAF's mean best ({naf_threshold:.2f}); "
            "'episodes / plain NAF's': the median episodes to that threshold over plain NAF's (all seeds must reach "
            "it). 'collapsed seeds': a final evaluation below the seed's own best by more than the range of plain NAF's "
            f"best returns ({naf_spread:.2f}). 'Re-evaluated': at the end of a run, its final policy and its best "
            "evaluation's policy on the same fresh episodes (--reeval-episodes; an eval env seeded 30000 + seed), best "
            "/ final and the paired drop with its standard error; the collapse rule on those values uses the range of "
            f"plain NAF's re-evaluated bests ({naf_spread_reeval:.2f}); blank for runs recorded without it. "
            "Wall time: two runs shared the 2 cores; model fit time: blank for runs recorded before it was.\n\n"
        )
        file.write(markdown_table(header, table) + "\n\n")
        if speed_rows:
            file.write(
                "Imagination speed with the true model (one thread, same starts and actions; the two paths timed back "
                f"to back {speed[0].get('repeats', 3)} times, the rates and the ratio medians over those pairs):\n\n"
            )
            file.write(markdown_table(speed_header, speed_rows) + "\n")
        if args.note:
            file.write(f"\n{args.note}\n")
    print(markdown_table(header, table))
    if speed_rows:
        print(markdown_table(speed_header, speed_rows))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="Reacher-v5")
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--samples", type=int, default=30_000, help="real samples per run of the model-based variants")
    parser.add_argument(
        "--baseline-samples", type=int, default=None, help="real samples of naf / naf_mpc0.5 (default --samples)"
    )
    parser.add_argument("--rollout-length", type=int, default=10)
    parser.add_argument("--threshold", type=float, default=None, help="a fixed return for an 'episodes to reach' column")
    parser.add_argument("--eval-every", type=int, default=1000)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument(
        "--reeval-episodes",
        type=int,
        default=100,
        help="at the end of a run, its final and its best evaluation's policy on this many fresh episodes each "
        "(the collapse rule's inputs; the reeval_ columns of the run CSV's last row); 0: off",
    )
    parser.add_argument(
        "--episode-length", type=int, default=None, help="real steps per episode [the env spec's max_episode_steps]"
    )
    parser.add_argument("--speed-envs", nargs="*", default=["Reacher-v5", "sb3_naf/Reacher3-v0", "sb3_naf/Canada2d-v0"])
    parser.add_argument("--jobs", type=int, default=2)
    add_runner_arguments(parser)
    parser.add_argument("--tag", default="acceleration")
    parser.add_argument("--out", default=RESULTS_DIR)
    parser.add_argument("--aggregate-only", action="store_true")
    parser.add_argument("--note", default="")
    args = parser.parse_args()
    args.baseline_samples = args.baseline_samples or args.samples
    import gymnasium as gym
    import torch as th

    import sb3_naf  # noqa: F401  (registers the sb3_naf/ envs)

    if args.episode_length is None:
        args.episode_length = gym.spec(args.env).max_episode_steps

    th.set_num_threads(1)
    run_dir = os.path.join(args.out, f"{args.tag}_runs")
    os.makedirs(run_dir, exist_ok=True)
    if not args.aggregate_only:
        jobs = []
        for variant in args.variants:
            budget = args.baseline_samples if variant in ("naf", "naf_mpc0.5") else args.samples
            for seed in args.seeds:
                jobs.append((args.env, variant, seed, budget))
        jobs.sort(key=lambda job: ("imr" not in job[1], "mpc" not in job[1]))  # the slowest first
        paths = [run_path(run_dir, env_id, variant, seed) for env_id, variant, seed, _ in jobs]
        run_grid("acceleration", "run_one", [(*job, args) for job in jobs], paths, args.jobs, args.ray_address)
    speed = [imagination_speed(env_id, 100, args.rollout_length, 21) for env_id in args.speed_envs]
    aggregate(args, run_dir, speed)


if __name__ == "__main__":
    main()
