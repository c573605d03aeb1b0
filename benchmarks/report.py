"""
The results page: every result set in ``benchmarks/results/`` on one markdown page, in the paper's table forms.

Sections: (1) the paper's Table 1 form (best return and episodes to within 5% of the best, NAF vs DDPG with TD3 and
SAC) from learning.py's run CSVs, with interquartile means and stratified-bootstrap 95% confidence intervals across
seeds (``rliable``); (2) the paper's Table 2 form (model-based acceleration) from ``acceleration*.json`` and
``learned_models_*.json``, beside the paper's numbers; (3) the learning-curve plots; (4) every known difference from
the paper, each with where it is in the code; (5) how to replicate (each result file's recorded command, commit,
versions and machine, plus ``make benchmarks``); (6) the result sets found and those missing.

The page is a function of the result files only (no clock, sorted everywhere, a fixed bootstrap seed): the same
inputs give the same bytes. Missing or unreadable files are listed, never fatal.

    python benchmarks/report.py                                    # writes benchmarks/results/README.md
    python benchmarks/report.py --results /tmp/bench --out /tmp/bench/README.md --reps 200
"""

import argparse
import csv
import fnmatch
import functools
import glob
import json
import math
import os
import re
import sys
import warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

BENCHMARKS_DIR = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(BENCHMARKS_DIR)
RESULTS_DIR = os.path.join(BENCHMARKS_DIR, "results")

#: Bootstrap seed and replications of the IQM confidence intervals (the seed makes the page reproducible).
BOOTSTRAP_SEED = 0
DEFAULT_REPS = 2000

#: The algorithms of the paper's Table 1 form (NAF vs DDPG, with TD3 and SAC), in the order shown.
TABLE1_ALGOS = ("naf", "ddpg", "td3", "sac")
BASELINES = ("ddpg", "td3", "sac")
#: The paper's domains planned for Table 1 (learning.py ``--envs ... --algos naf ddpg td3 sac``).
TABLE1_ENVS = ("sb3_naf/CartpoleSwingup-v0", "sb3_naf/Reacher3-v0", "sb3_naf/Peg-v0")
TABLE1_COMMAND = (
    "python benchmarks/learning.py --envs sb3_naf/CartpoleSwingup-v0 sb3_naf/Reacher3-v0 sb3_naf/Peg-v0 "
    "--algos naf ddpg td3 sac --tag table1 --timesteps 10000 --eval-freq 1000 --eval-episodes 10"
)

#: The main paper's Table 1 (best return / episodes to within 5% of the best, NAF vs DDPG) is not in the repository
#: (``shared/paper/`` holds the appendix only, whose "Table 1" is the list of domains). Fill in as
#: {paper domain: {algo: (best return, episodes)}} with the numbers as printed, if the main text is added.
PAPER_TABLE1: dict[str, dict[str, tuple[str, str]]] = {}

#: Where the paper's Table 2 numbers below are printed.
PAPER_TABLE2_SOURCE = "shared/paper/naf_appendix.md, section 1.5, Table 2"
#: The paper's Table 2 (best-case acceleration with true models), as printed: domain -> column -> (best test reward,
#: episodes to reach 5% of the best value). Columns: "-" plain NAF, "0.5" MPC-0.5, "ImR" imagination rollouts
#: (l = 10 on reacher and canada2d, 5 on cheetah), "ImR,0.5" and "ImR,1" ImR with MPC-0.5 / MPC-1.
PAPER_TABLE2: dict[str, dict[str, tuple[str, str]]] = {
    "Reacher": {
        "-": ("-0.488", "740"),
        "0.5": ("-0.449", "670"),
        "ImR": ("-0.448", "450"),
        "ImR,0.5": ("-0.426", "430"),
        "ImR,1": ("-0.548", "90"),
    },
    "Canada2d": {
        "-": ("-6.23", "1970"),
        "0.5": ("-6.23", "1580"),
        "ImR": ("-5.89", "570"),
        "ImR,0.5": ("-5.88", "140"),
        "ImR,1": ("-12.0", "210"),
    },
    "Cheetah": {
        "-": ("7.00", "580"),
        "0.5": ("7.10", "1080"),
        "ImR": ("7.36", "590"),
        "ImR,0.5": ("7.29", "740"),
        "ImR,1": ("6.43", "390"),
    },
}
#: acceleration.py variant -> the paper's Table 2 column it corresponds to.
PAPER_TABLE2_COLUMN = {
    "naf": "-",
    "naf_mpc0.5": "0.5",
    "naf_imr": "ImR",
    "naf_imr_tau": "ImR",
    "naf_imr_mpc0.5": "ImR,0.5",
    "naf_imr_mpc0.5_tau": "ImR,0.5",
    "naf_imr_mpc1": "ImR,1",
    "naf_imr_mpc1_tau": "ImR,1",
}
#: env -> the paper's Table 2 domain (Reacher-v5 is Gymnasium's 2-DOF reacher, the paper's is 3-DOF: the same task
#: family, another arm and reward scale).
PAPER_TABLE2_DOMAIN = {
    "Reacher-v5": "Reacher",
    "sb3_naf/Reacher3-v0": "Reacher",
    "sb3_naf/Canada2d-v0": "Canada2d",
    "HalfCheetah-v5": "Cheetah",
}

#: Result sets the benchmarks produce (fnmatch pattern of the tag, what it measures, the command that makes it).
EXPECTED_SETS: tuple[tuple[str, str, str], ...] = (
    ("throughput_cpu", "env steps/s of NAF vs DDPG and TD3, equal work per step (CPU)", "python benchmarks/throughput.py"),
    ("throughput_cuda", "the same on a GPU (needs one)", "python benchmarks/throughput.py --device cuda"),
    ("learning", "learning curves, NAF vs DDPG, TD3, SAC at equal env-step budgets", "python benchmarks/learning.py"),
    ("exploration", "NAF-P (PrecisionOUNoise) vs OU vs Gaussian exploration", "python benchmarks/exploration.py"),
    (
        "exploration_domains",
        "NAF-P vs OU vs Gaussian exploration on the paper's Canada2d and Swimmer6",
        "python benchmarks/exploration.py --envs sb3_naf/Canada2d-v0 sb3_naf/Swimmer6-v0 --timesteps 20000 "
        "--eval-episodes 10 --tag exploration_domains",
    ),
    ("domains", "the paper's task domains: sizes, horizons, random vs scripted returns", "python benchmarks/domains.py"),
    ("mpc", "iLQG-MPC on the true model: control rate and returns", "python benchmarks/mpc.py"),
    ("mpc_mixing", "MPC-x: a fraction x of MPC episodes in NAF's replay data", "python benchmarks/mpc_mixing.py"),
    (
        "mu_penalty",
        "ablation of the mu saturation penalty (learning rates 1e-3 and 1e-2)",
        "python benchmarks/learning.py --algos naf naf_nopenalty naf_lr1e2 naf_lr1e2_nopenalty --tag mu_penalty "
        "--reference naf",
    ),
    ("acceleration", "the paper's Table 2 form: ImR and MPC-x with the true model", "python benchmarks/acceleration.py"),
    (
        "acceleration_canada2d*",
        "the paper's Table 2 form on sb3_naf/Canada2d-v0",
        "python benchmarks/acceleration.py --env sb3_naf/Canada2d-v0 --tag acceleration_canada2d",
    ),
    (
        "learned_models",
        "Algorithm 2 with learned local models (TVLG, KL-iLQG, iLQG-x): speed-ups and timings",
        "python benchmarks/learned_models.py",
    ),
)
#: Descriptions of tags that are not expected sets themselves.
EXTRA_DESCRIPTIONS = (
    ("learned_models_8k", "Algorithm 2 with learned local models at twice the budget (8000 real samples): speed-ups"),
    ("learned_models_*", "the paper's Table 2 form with learned local models on one env"),
)

#: Every difference between this implementation (and its benchmarks) and the paper that the code and docs establish.
#: Each item: the text and where it is, as (path relative to the repository root, a string found in that file);
#: report.py checks each string is still there and flags the item when it is not (tests/test_report.py fails then).
DIFFERENCES: tuple[tuple[str, tuple[tuple[str, str], ...]], ...] = (
    (
        "Gradient steps per env step: every NAF entry of the zoo configs (which the learning, exploration, MPC-x and "
        "acceleration benchmarks read) does 1 update per env step, and throughput.py sets 1 too; the paper used I = 5 "
        "for NAF and DDPG alike. NAF's own default is 5. The SB3 baselines run their defaults (DDPG and TD3: 1 per "
        "step).",
        (("sb3_naf/zoo_configs/naf.yml", "gradient_steps: 1"), ("sb3_naf/naf/naf.py", "gradient_steps: int = 5")),
    ),
    (
        "mu saturation penalty: the loss adds mu_penalty_coef * mean_batch sum_i relu(|z_i| - 3)^2 on mu's pre-tanh "
        "activation z (coefficient 0.1, on by default); Algorithm 1 has no such term (ablation: `mu_penalty` set).",
        (("sb3_naf/common/naf_math.py", "def mu_saturation_penalty"), ("sb3_naf/naf/naf.py", "mu_penalty_coef: float = 0.1")),
    ),
    (
        "mu is tanh-bounded in [-1, 1] and rescaled to the env's bounds; the paper's text in the repository does not say "
        "how mu respects the action bounds.",
        (("sb3_naf/naf/policies.py", "th.tanh(mu_preact)"),),
    ),
    (
        "L's log-diagonal is clamped to [-10, 5] before exp (a guard against the overflow of earlier NAF code); the paper "
        "(DESIGN.md's summary) exponentiates the diagonal, with no clamp stated.",
        (("sb3_naf/common/naf_math.py", "th.exp(th.clamp(log_diag, log_diag_min, log_diag_max))"),),
    ),
    (
        "Network: separate 2 x 200 ReLU towers for V, mu and L by default (the paper: two layers of 200 ReLU units "
        "producing V, L and mu); a shared trunk is `net_arch=[200, 200]` (it collapsed in 1 of 3 Reacher-v5 seeds). "
        "The mu and L output layers start small (uniform +-3e-3, DDPG's appendix), which the paper does not state.",
        (("sb3_naf/naf/policies.py", 'TOWER_KEYS = ("v", "mu", "l")'), ("sb3_naf/naf/policies.py", "uniform_(-3e-3, 3e-3)")),
    ),
    (
        "Batch normalisation off and learning rate 1e-3 in every zoo config: the paper tuned batch norm, learning rate "
        "{1e-4, 1e-3, 1e-2} and noise {0.1, 0.3, 1.0} per task, and its true-model (Table 2) runs used batch norm on, "
        "lr 1e-3 and exploration size 0.3; the Reacher-v5 zoo entry (used by acceleration.py) has Gaussian noise 0.1 "
        "and no batch norm.",
        (
            ("sb3_naf/naf/policies.py", "batch_norm: bool = False"),
            ("sb3_naf/naf/naf.py", "learning_rate: float | Schedule = 1e-3"),
        ),
    ),
    (
        "Settings the paper does not give are SB3's TD3 defaults: batch 256, tau 0.005, gamma 0.99, buffer 1e6, and "
        "learning_starts = 100 steps of uniform random actions before mu acts.",
        (("sb3_naf/naf/naf.py", "batch_size: int = 256"), ("sb3_naf/naf/naf.py", "learning_starts: int = 100")),
    ),
    (
        "Exploration: the zoo configs use temporally independent Gaussian noise (0.1; 0.3 on Canada2d, Peg, "
        "CartpoleSwingup, Reacher3FixedTarget), added to mu in the scaled [-1, 1] action space and clipped; the "
        "appendix (1.2) adopts DDPG's Ornstein-Uhlenbeck noise. OU and NAF-P are available (`exploration` sets).",
        (
            ("sb3_naf/zoo_configs/naf.yml", "noise_type: 'normal'"),
            ("sb3_naf/naf/naf.py", "np.clip(scaled_action + noise_sample, -1, 1)"),
        ),
    ),
    (
        "NAF-P (appendix 1.2, Eq. 3): the paper's unspecified 'heuristic adaptive-scaling trick' is c = sigma^2 / v, v a "
        "moving average (weight 0.01) of tr(P^-1)/n; the precision is switched on after `precision_start` noise draws "
        "(env steps; 5000 in the benchmark configs) where the paper's Figure 1 starts it at episode 200; an "
        "ill-conditioned precision (condition number > 1e8) falls back to isotropic noise.",
        (
            ("sb3_naf/common/noise.py", "self.scale = self.sigma**2 / self._mean_variance"),
            ("benchmarks/configs/naf_precision.yml", "noise_precision_start: 5000"),
        ),
    ),
    (
        "Baselines: SB3's DDPG (net [400, 300], 1 update per step), TD3 and SAC defaults with Gaussian noise 0.1 for "
        "DDPG/TD3 on every env (NAF's zoo entries use 0.3 on Peg, CartpoleSwingup, Canada2d and Reacher3FixedTarget), "
        "at NAF's budgets; the paper's DDPG also did I = 5 updates per step with its own tuned settings. TD3 and SAC "
        "are not in the paper.",
        (("sb3_naf/zoo_configs/ddpg.yml", "SB3's ddpg defaults"), ("sb3_naf/zoo_configs/td3.yml", "noise_std: 0.1")),
    ),
    (
        "Algorithm 2's schedule with I = 1 in the benchmarks: per real step 1 update on a real and l = 10 on imagined "
        "minibatches (the schedule makes the train() call 11 updates while imagined rows exist; before, 1), one real "
        "then l imagined in turn; the paper's I = 5 would be 5 + 50. The learned_models rows marked l = 3 / l = 1 (not "
        "in the paper) use 1 + l updates per real step.",
        (
            ("sb3_naf/common/schedule.py", "return real_updates * (1 + self.imagined_per_real)"),
            ("benchmarks/acceleration.py", "paper_schedule(1, length, tau=tau, **store)"),
        ),
    ),
    (
        "Target-rate option (not in the paper): `paper_schedule(..., tau=0.005)` spreads the Polyak rate over the "
        "1 + l updates of a real step (tau / (1 + l)), so the target moves per real step as without imagination "
        "(acceleration.py's `_tau` variants); the paper's form, tau after every update, is the default.",
        (("sb3_naf/common/schedule.py", "return tau / (1 + self.imagined_per_real)"),),
    ),
    (
        "Imagination rollouts: m = 10 rollouts of l = 10 steps every k = 10 real steps, started from the last 5 real "
        "episodes, into a separate 100k-transition store (oldest overwritten); the paper gives l but not m, the "
        "frequency or R_f's size. The cut-off after l steps is stored as a truncation (it bootstraps).",
        (
            ("sb3_naf/callbacks/imagination.py", "recent_episodes: int = 5"),
            ("sb3_naf/common/buffers.py", "imagined_buffer_size: int = 100_000"),
        ),
    ),
    (
        "The learned NN model is a PETS/MBPO-style probabilistic ensemble (7 members, 5 elites, 4 x 200 SiLU, refitted "
        "every 1000 steps in acceleration.py); the paper's NN model is not described in the repository's text (it "
        "reports that NN models negated the benefits).",
        (("sb3_naf/dynamics/ensemble.py", "n_members: int = 7"),),
    ),
    (
        "TVLG fit: the ridge on the [x; u] covariance is relative to each input's variance (cbfinn/gps add an absolute "
        "1e-6 I, which biased F on low-variance states), and the default Normal-inverse-Wishart prior is one global "
        'Gaussian over the pooled transitions (Levine & Abbeel 2014 use a GMM; `prior="gmm"` is available).',
        (
            ("sb3_naf/dynamics/tvlg/gaussian.py", "The ridge is relative to each input's variance"),
            ("sb3_naf/dynamics/tvlg/model.py", 'prior: str | None = "global"'),
        ),
    ),
    (
        "KL-constrained iLQG: the dual variable eta is found by a secant step on log KL vs log eta with bisection "
        "fallback, to within 10% of epsilon (gps: a log-bracket search); epsilon = 1.0, adapted from predicted vs actual "
        "improvement.",
        (("sb3_naf/control/kl_ilqg.py", "kl_tolerance: float = 0.1"),),
    ),
    (
        "Learned local models (LearnedILQGCallback): refit every 5 real episodes (the paper's n = 5) on the last 10 "
        "stored episodes; the first KL step's previous controller is a linear-Gaussian fit to the algorithm's own "
        "behaviour; iLQG-1 is refused. The paper's B / B_old bookkeeping is summarised in DESIGN.md only.",
        (
            ("sb3_naf/callbacks/learned_models.py", "store_episodes: int = 10"),
            ("sb3_naf/callbacks/learned_models.py", "refit_every: int = 5"),
        ),
    ),
    (
        "iLQG / MPC: Levenberg-Marquardt regularisation on Q_uu with Tassa et al.'s schedule and a box-constrained "
        "feed-forward QP (Tassa 2014); the benchmarks' MPC uses H = 20, 1 iteration per control step, forward "
        "differences and 5 line-search steps (ILQG's default: 11), deterministic MPC episodes unless c > 0 "
        "(mpc_mixing.py's c = 0.02 rows). The appendix in the repository gives neither H nor the MPC episodes' noise "
        "(DESIGN.md's summary: 1-3 iLQG iterations per control step).",
        (
            ("sb3_naf/control/ilqg.py", "10 ** np.linspace(0, -3, 11)"),
            ("benchmarks/acceleration.py", 'ilqg_kwargs={"alphas": 10 ** np.linspace(0, -3, 5)}, fd_method="forward"'),
        ),
    ),
    (
        "Sample accounting: every real env step counts against the budget, MPC's and iLQG-x's included, and Table 2's "
        "'episodes' are real samples / episode length; the appendix does not say how its MPC-x episodes were counted.",
        (("benchmarks/acceleration.py", "return mpc.total_timesteps if mpc is not None else model.num_timesteps"),),
    ),
    (
        "The paper's domains are re-implemented from the appendix's one-line descriptions (Table 1 there): rewards, "
        "horizons, time steps, start distributions and scripted controllers are this package's, so returns are not "
        "comparable with the paper's in absolute value (its Table 2 reacher returns are about -0.45, Reacher-v5's "
        "about -3.4 here).",
        (("sb3_naf/envs/__init__.py", "PAPER_DOMAINS: dict[str, str] = {"),),
    ),
    (
        "Cheetah and Walker2d are Gymnasium's HalfCheetah-v5 and Walker2d-v5; Ant is AntTarget on Gymnasium's Ant model "
        "with a fixed target; Swimmer6 swims in Gymnasium's viscous fluid.",
        (
            ("sb3_naf/envs/__init__.py", '"Cheetah": "HalfCheetah-v5"'),
            ("sb3_naf/envs/__init__.py", '"Walker2d": "Walker2d-v5"'),
        ),
    ),
    (
        "Table 2's reacher in acceleration.py is Gymnasium's 2-DOF Reacher-v5 (50-step episodes); the paper's is the "
        "3-DOF random-target reacher (here sb3_naf/Reacher3-v0).",
        (("benchmarks/acceleration.py", 'parser.add_argument("--env", default="Reacher-v5")'),),
    ),
    (
        "Budgets: learning.py runs 10k env steps on Pendulum-v1 and 30k (600 episodes) on Reacher-v5; acceleration.py "
        "10k real samples (200 episodes) for the ImR rows and 30k for plain NAF / MPC-0.5; the zoo's Table 1 budgets are "
        "20k steps on CartpoleSwingup and Peg and 200k on Reacher3. The paper's runs needed 740 (reacher) to 1970 "
        "(canada2d) episodes to come within 5% of their best.",
        (
            ("benchmarks/learning.py", 'DEFAULT_STEPS = {"Pendulum-v1": 10_000, "Reacher-v5": 30_000}'),
            ("sb3_naf/zoo_configs/naf.yml", "n_timesteps: 200000"),
        ),
    ),
    (
        "Evaluation: the deterministic policy mu every 2000 env steps on 20 episodes (learning.py) or every 1000 real "
        "samples on 10 (acceleration.py), 3 seeds; 'episodes to within 5% of best' therefore has the evaluation "
        "interval's resolution. The paper's evaluation protocol and seed count are not in the repository's text.",
        (
            ("benchmarks/learning.py", '"--eval-freq", type=int, default=2000'),
            ("benchmarks/acceleration.py", '"--eval-every", type=int, default=1000'),
        ),
    ),
    (
        "Options beyond the paper, off by default: Huber loss, gradient-norm clipping, n-step returns, HER, and switching "
        "imagination off after a number of episodes (the paper did so after 130 episodes on gripper; no benchmark "
        "here runs gripper).",
        (
            ("sb3_naf/naf/naf.py", 'loss: str = "mse"'),
            ("sb3_naf/callbacks/imagination.py", "stop_after_episodes: int | None = None"),
        ),
    ),
)


# ---------------------------------------------------------------------------------------------------------------------
# Reading the result files


@dataclass
class ResultSet:
    """One result set: the files that share a tag (``<tag>.json``, ``.csv``, ``.md``, ``.png``, ``<tag>_runs/``)."""

    tag: str
    data: dict[str, Any] | None = None  #: the parsed JSON, None if absent or unreadable
    error: str | None = None  #: why the JSON could not be read
    files: list[str] = field(default_factory=list)  #: names of the files present (sorted)
    run_dir: str | None = None  #: the runs folder, if present


def load_json(path: str) -> tuple[dict[str, Any] | None, str | None]:
    """
    :param path: a JSON file (the benchmarks write NaN as ``NaN``, which ``json`` reads)
    :return: (the object, None), or (None, why it could not be read)
    """
    try:
        with open(path) as file:
            data = json.load(file)
    except (OSError, ValueError) as error:
        return None, f"{type(error).__name__}: {error}"
    if not isinstance(data, dict):
        return None, "not a JSON object"
    return data, None


def find_result_sets(results_dir: str, exclude: Sequence[str] = ()) -> list[ResultSet]:
    """
    :param results_dir: the results folder
    :param exclude: file names to ignore (the page itself, its plots)
    :return: one ResultSet per tag found (a JSON, a markdown table or a runs folder), sorted by tag
    """
    sets: dict[str, ResultSet] = {}
    for name in sorted(os.listdir(results_dir)) if os.path.isdir(results_dir) else []:
        path = os.path.join(results_dir, name)
        if name in exclude or name.startswith(".") or name.startswith("report_"):
            continue
        if os.path.isdir(path) and name.endswith("_runs"):
            entry = sets.setdefault(name[: -len("_runs")], ResultSet(name[: -len("_runs")]))
            entry.run_dir = path
            entry.files.append(name + "/")
        elif os.path.isfile(path) and os.path.splitext(name)[1] in (".json", ".csv", ".md", ".png"):
            stem, ext = os.path.splitext(name)
            if ext == ".md" and stem.upper() == "README":
                continue
            entry = sets.setdefault(stem, ResultSet(stem))
            entry.files.append(name)
            if ext == ".json":
                entry.data, entry.error = load_json(path)
    return [sets[tag] for tag in sorted(sets)]


def read_csv(path: str) -> list[dict[str, str]] | None:
    """
    :param path: a CSV file
    :return: the rows of a CSV file as dicts, or None if it cannot be read
    """
    try:
        with open(path, newline="") as file:
            return list(csv.DictReader(file))
    except (OSError, csv.Error, UnicodeDecodeError):
        return None


def to_float(value: Any) -> float:
    """
    :param value: a cell or JSON value
    :return: ``value`` as a float, NaN where it is not a number (empty cells, None)
    """
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


@dataclass
class Curve:
    """One seed's evaluation curve."""

    seed: int
    steps: np.ndarray  #: env steps (or real samples) at each evaluation, increasing
    returns: np.ndarray  #: mean evaluation return at each evaluation (NaN after a divergence)
    diverged: bool = False


LEARNING_COLUMNS = ("env", "algo", "seed", "timesteps", "mean_return")
ACCELERATION_COLUMNS = ("samples", "eval_mean")


def run_csvs(run_dir: str) -> list[str]:
    """
    :param run_dir: a runs folder
    :return: the CSV files of a runs folder, sorted
    """
    return sorted(glob.glob(os.path.join(glob.escape(run_dir), "*.csv")))


def is_learning_runs(run_dir: str | None) -> bool:
    """
    :param run_dir: a runs folder, or None
    :return: whether the runs folder holds learning.py runs (columns env, algo, seed, timesteps, mean_return)
    """
    if run_dir is None:
        return False
    for path in run_csvs(run_dir):
        rows = read_csv(path)
        if rows:
            return all(column in rows[0] for column in LEARNING_COLUMNS)
    return False


def learning_curves(run_dir: str) -> dict[tuple[str, str], list[Curve]]:
    """
    :param run_dir: a learning.py runs folder (one CSV per env, algo and seed)
    :return: (env, algo) -> one Curve per seed, sorted by seed
    """
    grouped: dict[tuple[str, str, int], list[dict[str, str]]] = {}
    for path in run_csvs(run_dir):
        for row in read_csv(path) or []:
            if not all(row.get(column) not in (None, "") for column in LEARNING_COLUMNS):
                continue
            grouped.setdefault((row["env"], row["algo"], int(row["seed"])), []).append(row)
    curves: dict[tuple[str, str], list[Curve]] = {}
    for (env_id, algo, seed), rows in sorted(grouped.items()):
        rows.sort(key=lambda r: int(r["timesteps"]))
        curve = Curve(
            seed,
            np.array([int(r["timesteps"]) for r in rows]),
            np.array([to_float(r["mean_return"]) for r in rows]),
            any(r.get("diverged") == "True" for r in rows),
        )
        curves.setdefault((env_id, algo), []).append(curve)
    return curves


def acceleration_curves(run_dir: str, env_id: str) -> dict[str, list[Curve]]:
    """
    :param run_dir: an acceleration.py / learned_models.py runs folder (``<env>_<variant>_seed<n>.csv``)
    :param env_id: the env whose runs to read
    :return: variant -> one Curve per seed (real samples, evaluation returns), sorted by seed
    """
    pattern = re.compile(re.escape(env_id.replace("/", "_")) + r"_(.+)_seed(\d+)\.csv$")
    found: dict[str, list[Curve]] = {}
    for path in run_csvs(run_dir):
        match = pattern.match(os.path.basename(path))
        rows = read_csv(path) if match else None
        if not match or not rows or not all(column in rows[0] for column in ACCELERATION_COLUMNS):
            continue
        curve = Curve(
            int(match.group(2)),
            np.array([to_float(r["samples"]) for r in rows]),
            np.array([to_float(r["eval_mean"]) for r in rows]),
        )
        found.setdefault(match.group(1), []).append(curve)
    return {variant: sorted(curves, key=lambda c: c.seed) for variant, curves in sorted(found.items())}


@functools.cache
def episode_length(env_id: str) -> int | None:
    """
    :param env_id: a Gymnasium env id (``sb3_naf/`` ids are registered by importing sb3_naf)
    :return: the env spec's ``max_episode_steps``, None if the env or its spec is unknown
    """
    try:
        import gymnasium

        import sb3_naf  # noqa: F401  (registers the sb3_naf/ envs)

        steps = gymnasium.spec(env_id).max_episode_steps
    except Exception:  # an unknown env id, a missing dependency: the table says "n/a"
        return None
    return int(steps) if steps else None


@functools.cache
def paper_domain_names() -> dict[str, str]:
    """:return: env id -> the paper's domain name (``sb3_naf.envs.PAPER_DOMAINS`` inverted; empty if unavailable)"""
    try:
        from sb3_naf.envs import PAPER_DOMAINS
    except Exception:
        return {}
    return {env_id: name for name, env_id in PAPER_DOMAINS.items()}


# ---------------------------------------------------------------------------------------------------------------------
# Statistics


def within_5_percent(best: float) -> float:
    """
    :param best: a best return
    :return: the return 5% short of ``best`` (returns may be negative: 5% of its magnitude)
    """
    return best - 0.05 * abs(best)


def best_return(curve: Curve) -> float:
    """
    :param curve: one seed's evaluation curve
    :return: the best evaluation return of the curve (NaN if none is finite)
    """
    finite = curve.returns[np.isfinite(curve.returns)]
    return float(finite.max()) if len(finite) else math.nan


def final_return(curve: Curve) -> float:
    """
    :param curve: one seed's evaluation curve
    :return: the last evaluation return (NaN after a divergence)
    """
    return float(curve.returns[-1]) if len(curve.returns) else math.nan


def first_reaching(curve: Curve, threshold: float) -> float:
    """
    :param curve: one seed's evaluation curve
    :param threshold: a return (NaN: none)
    :return: the steps at the curve's first evaluation with a return >= ``threshold`` (NaN if none, or no threshold)
    """
    if not math.isfinite(threshold):
        return math.nan
    reached = np.flatnonzero(curve.returns >= threshold)
    return float(curve.steps[reached[0]]) if len(reached) else math.nan


def steps_to_own_best(curve: Curve) -> float:
    """
    :param curve: one seed's evaluation curve
    :return: the steps at the first evaluation within 5% of the curve's own best (NaN if it has no finite return)
    """
    return first_reaching(curve, within_5_percent(best_return(curve)))


@functools.lru_cache(maxsize=1)
def load_rliable() -> tuple[Any, Any, str | None]:
    """:return: (rliable.library, rliable.metrics, None), or (None, None, why rliable cannot be imported)"""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            from rliable import library, metrics
    except Exception as error:  # ImportError, or arch < 8 failing on pandas >= 3 (TypeError)
        return None, None, f"{type(error).__name__}: {error}"
    return library, metrics, None


def iqm_interval(scores: Sequence[float], reps: int) -> tuple[float, float, float] | None:
    """
    Interquartile mean across seeds with a stratified-bootstrap 95% confidence interval (rliable, percentile method,
    a fixed seed per call, so the result does not depend on what else the page computes).

    :param scores: one score per seed (non-finite ones are left out)
    :param reps: bootstrap replications
    :return: (IQM, lower, upper), or None when rliable is unavailable or no score is finite
    """
    library, metrics, _ = load_rliable()
    values = np.array([s for s in scores if math.isfinite(s)], dtype=np.float64)
    if library is None or len(values) == 0:
        return None
    # rliable 1.2's StratifiedBootstrap draws its resampling indices from NumPy's global generator (update_indices
    # calls np.random.choice) and ignores random_state there: seed the global generator for the call, then restore it.
    global_state = np.random.get_state()
    np.random.seed(BOOTSTRAP_SEED)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # arch's FutureWarning about random_state, which rliable passes
            points, intervals = library.get_interval_estimates(
                {"x": values.reshape(-1, 1)},
                lambda x: np.array([metrics.aggregate_iqm(x)]),
                reps=reps,
                confidence_interval_size=0.95,
                random_state=np.random.RandomState(BOOTSTRAP_SEED),
            )
    finally:
        np.random.set_state(global_state)
    return float(points["x"][0]), float(intervals["x"][0, 0]), float(intervals["x"][1, 0])


# ---------------------------------------------------------------------------------------------------------------------
# Formatting


def fmt(value: float | None, digits: int = 2) -> str:
    """
    :param value: a number
    :param digits: decimals
    :return: ``value`` with ``digits`` decimals, "n/a" for None / NaN (no negative zero)
    """
    if value is None or not math.isfinite(value):
        return "n/a"
    text = f"{value:.{digits}f}"
    return text[1:] if text.startswith("-") and float(text) == 0 else text


def fmt_episodes(value: float) -> str:
    """
    :param value: episodes (or steps)
    :return: an episode count: an integer where it is one, else one decimal; "n/a" for NaN
    """
    if not math.isfinite(value):
        return "n/a"
    return f"{value:.0f}" if float(value).is_integer() else f"{value:.1f}"


def mean_std(values: Sequence[float]) -> str:
    """
    :param values: one value per seed
    :return: "mean ± std" over the finite values (population std, as the benchmark scripts report)
    """
    finite = [v for v in values if math.isfinite(v)]
    if not finite:
        return "n/a"
    return f"{fmt(float(np.mean(finite)))} ± {fmt(float(np.std(finite)))}"


def fmt_interval(interval: tuple[float, float, float] | None) -> str:
    """
    :param interval: (IQM, lower, upper) or None
    :return: "IQM [lower, upper]" or "n/a"
    """
    if interval is None:
        return "n/a"
    return f"{fmt(interval[0])} [{fmt(interval[1])}, {fmt(interval[2])}]"


def markdown_table(header: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    """
    :param header: the column names
    :param rows: the rows, one value per column
    :return: a GitHub markdown table (``|`` in cells escaped)
    """

    def cell(value: Any) -> str:
        """
        :param value: a cell
        :return: the escaped cell
        """
        return str(value).replace("|", "\\|").replace("\n", " ")

    lines = ["| " + " | ".join(cell(h) for h in header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)


def code_span(text: str) -> str:
    """
    :param text: the text
    :return: ``text`` as inline code, also when it contains backticks
    """
    fence = "``" if "`" in text else "`"
    return f"{fence} {text} {fence}" if fence == "``" else f"`{text}`"


def label(algo: str) -> str:
    """
    :param algo: an algorithm or variant name
    :return: the display name of an algorithm or variant (``naf_shared`` -> ``NAF SHARED``)
    """
    return algo.upper().replace("_", " ")


def relative(path: str, start: str) -> str:
    """
    :param path: a file or folder
    :param start: the folder the link is relative to
    :return: ``path`` relative to the folder ``start``, with forward slashes (for markdown links)
    """
    return os.path.relpath(path, start).replace(os.sep, "/")


def describe(tag: str, results_dir: str) -> str:
    """
    :param tag: a result set's tag
    :param results_dir: the results folder (for the markdown heading of an unknown set)
    :return: what the set measures: the known description, else the first heading of ``<tag>.md``
    """
    for pattern, text, *_ in (*EXPECTED_SETS, *EXTRA_DESCRIPTIONS):
        if fnmatch.fnmatchcase(tag, pattern):
            return text
    try:
        with open(os.path.join(results_dir, tag + ".md")) as file:
            first = file.readline().strip()
    except OSError:
        return ""
    return first.lstrip("#").strip()


def order_algos(algos: Iterable[str]) -> list[str]:
    """
    :param algos: algorithm names (repeats allowed)
    :return: the Table 1 algorithms first (NAF, DDPG, TD3, SAC), then the others sorted
    """
    seen = set(algos)
    return [a for a in TABLE1_ALGOS if a in seen] + sorted(seen - set(TABLE1_ALGOS))


# ---------------------------------------------------------------------------------------------------------------------
# Section 1: the paper's Table 1 form


@dataclass
class Table1Row:
    """One (result set, env, algorithm) of the Table 1 form."""

    tag: str
    env: str
    algo: str
    curves: list[Curve]
    bests: list[float]
    finals: list[float]
    episodes: list[float]  #: per seed: episodes to within 5% of the seed's own best (steps if the length is unknown)
    length: int | None  #: episode length in env steps
    best_iqm: tuple[float, float, float] | None
    final_iqm: tuple[float, float, float] | None


def table1_row(tag: str, env_id: str, algo: str, curves: list[Curve], reps: int) -> Table1Row:
    """
    :param tag: the result set
    :param env_id: the env
    :param algo: the algorithm
    :param curves: one curve per seed
    :param reps: bootstrap replications of the IQM intervals
    :return: the row's statistics
    """
    length = episode_length(env_id)
    bests = [best_return(c) for c in curves]
    finals = [final_return(c) for c in curves]
    steps = [steps_to_own_best(c) for c in curves]
    episodes = [s / length if length else s for s in steps]
    return Table1Row(
        tag, env_id, algo, curves, bests, finals, episodes, length, iqm_interval(bests, reps), iqm_interval(finals, reps)
    )


def budget(curves: list[Curve]) -> str:
    """
    :param curves: one curve per seed
    :return: the env steps of the runs' last evaluations ("30000", or "28000-30000" when they differ)
    """
    ends = sorted({int(c.steps[-1]) for c in curves if len(c.steps)})
    if not ends:
        return "n/a"
    return str(ends[0]) if len(ends) == 1 else f"{ends[0]}-{ends[-1]}"


def median_episodes(episodes: Sequence[float]) -> str:
    """
    :param episodes: one entry per seed (NaN: not reached)
    :return: "median (per seed: a, b, c)" of the episodes to within 5% of each seed's best
    """
    finite = [e for e in episodes if math.isfinite(e)]
    if not finite:
        return "n/a"
    return f"{fmt_episodes(float(np.median(finite)))} ({', '.join(fmt_episodes(e) for e in episodes)})"


def table1_rows(sets: list[ResultSet], reps: int, with_baselines: bool) -> list[Table1Row]:
    """
    :param sets: all result sets
    :param reps: bootstrap replications
    :param with_baselines: True: the sets with a DDPG / TD3 / SAC run (Table 1 proper); False: the other learning.py
        sets (ablations in the same form)
    :return: one row per (set, env, algorithm), sets and envs sorted, algorithms in Table 1 order
    """
    rows = []
    for entry in sets:
        if not is_learning_runs(entry.run_dir):
            continue
        curves = learning_curves(entry.run_dir)  # type: ignore[arg-type]
        if any(algo in BASELINES for _, algo in curves) != with_baselines:
            continue
        for env_id in sorted({env for env, _ in curves}):
            for algo in order_algos(a for e, a in curves if e == env_id):
                rows.append(table1_row(entry.tag, env_id, algo, curves[(env_id, algo)], reps))
    return rows


def table1_markdown(rows: list[Table1Row]) -> str:
    """
    :param rows: the Table 1 rows
    :return: the Table 1 form of ``rows`` as a markdown table, with the paper's numbers where the repo has them
    """
    header = ["set", "env", "paper domain", "algo", "seeds", "budget (env steps)", "best return", "best IQM [95% CI]"]
    header += ["final return", "final IQM [95% CI]", "episodes to 5% of own best: median (per seed)", "diverged seeds"]
    show_paper = bool(PAPER_TABLE1)
    if show_paper:
        header += ["paper best", "paper episodes"]
    table = []
    for row in rows:
        domain = paper_domain_names().get(row.env, "")
        cells: list[Any] = [row.tag, f"`{row.env}`", domain, label(row.algo), len(row.curves), budget(row.curves)]
        cells += [mean_std(row.bests), fmt_interval(row.best_iqm), mean_std(row.finals), fmt_interval(row.final_iqm)]
        episodes = median_episodes(row.episodes)
        cells += [episodes if row.length else f"{episodes} env steps", sum(c.diverged for c in row.curves)]
        if show_paper:
            paper = PAPER_TABLE1.get(domain, {}).get(row.algo)
            cells += list(paper) if paper else ["", ""]
        table.append(cells)
    return markdown_table(header, table)


def table1_section(sets: list[ResultSet], reps: int) -> tuple[str, list[Table1Row]]:
    """
    :param sets: all result sets
    :param reps: bootstrap replications
    :return: the section's markdown and its Table 1 rows (for the combined plots)
    """
    rows = table1_rows(sets, reps, with_baselines=True)
    others = table1_rows(sets, reps, with_baselines=False)
    _, _, rliable_error = load_rliable()
    seeds = sorted({len(r.curves) for r in rows + others})
    lines = [
        "## 1. The paper's Table 1 form: NAF vs DDPG, with TD3 and SAC",
        "",
        "From learning.py's run CSVs (`<set>_runs/`, one per env, algorithm and seed). Per seed: the best and the final "
        "(last) deterministic evaluation return, and the episodes until the first evaluation within 5% of that seed's "
        "own best (env steps / the env spec's `max_episode_steps`; the resolution is the evaluation interval). "
        "'best return' and 'final return': mean ± std over seeds. IQM: interquartile mean across seeds with a "
        f"stratified-bootstrap 95% confidence interval (`rliable.library.get_interval_estimates` with "
        f"`rliable.metrics.aggregate_iqm`, percentile method, {reps} replications, seed {BOOTSTRAP_SEED} for each "
        "interval).",
        "",
    ]
    if seeds and seeds[0] < 4:
        lines += [
            f"Small-sample IQM: these sets have {', '.join(map(str, seeds))} seeds per row. With fewer than 4 seeds the "
            "25% trimming removes no run (it cuts int(0.25 n) from each end), so the IQM equals the mean, and the "
            "bootstrap interval over 3 seeds cannot leave the range of the seeds' values: read it as a spread, not a "
            "population interval.",
            "",
        ]
    if rliable_error:
        lines += [f"**IQM and intervals not computed**: rliable cannot be imported ({rliable_error}).", ""]
    lines += [
        "The main paper's Table 1 numbers are not in the repository (`shared/paper/` holds the appendix only, whose "
        "Table 1 lists the domains), so no paper column is shown; the paper's returns are on its own domains' reward "
        "scales in any case (see the differences, section 4).",
        "",
    ]
    lines += [table1_markdown(rows) if rows else "No learning.py runs with a DDPG, TD3 or SAC baseline found.", ""]
    missing = [
        (env, algo) for env in TABLE1_ENVS for algo in TABLE1_ALGOS if not any(r.env == env and r.algo == algo for r in rows)
    ]
    if missing:
        by_env = {env: [label(a) for e, a in missing if e == env] for env in dict.fromkeys(e for e, _ in missing)}
        lines += [
            "Not run yet for the paper's domains: "
            + "; ".join(f"`{env}` ({', '.join(algos)})" for env, algos in by_env.items())
            + f". Command: {code_span(TABLE1_COMMAND)} (any `--tag`; the page reads every learning.py runs folder).",
            "",
        ]
    if others:
        lines += [
            "### Other learning-curve sets in the same form (NAF variants, no baseline)",
            "",
            table1_markdown(others),
            "",
        ]
    return "\n".join(lines), rows


# ---------------------------------------------------------------------------------------------------------------------
# Section 2: the paper's Table 2 form


@dataclass
class Table2Row:
    """One variant of one acceleration-style result set."""

    tag: str
    env: str
    variant: str
    seeds: int
    samples: int | None
    best_mean: float
    best_std: float
    episodes: list[float]  #: per seed: real episodes to within 5% of the seed's own best
    reached_naf: str  #: "k/n, median e": seeds that reached plain NAF's threshold
    from_runs: bool  #: computed here from the runs folder (the JSON has no record of this variant)


def variant_labels() -> dict[str, str]:
    """:return: acceleration.py's display names of the variants (empty if it cannot be imported)"""
    if BENCHMARKS_DIR not in sys.path:
        sys.path.insert(0, BENCHMARKS_DIR)
    try:
        from acceleration import LABELS
    except Exception:
        return {}
    return dict(LABELS)


def reach_cell(episodes: Sequence[float]) -> str:
    """
    :param episodes: one entry per seed (NaN: not reached)
    :return: "k/n, median e" of the seeds with a finite entry
    """
    reached = [e for e in episodes if math.isfinite(e)]
    return f"{len(reached)}/{len(episodes)}" + (f", median {fmt_episodes(float(np.median(reached)))}" if reached else "")


def record_row(tag: str, env_id: str, record: dict[str, Any]) -> Table2Row:
    """
    :param tag: the result set
    :param env_id: its env
    :param record: one entry of the JSON's ``results`` (acceleration.aggregate's keys)
    :return: the row
    """
    episodes = [to_float(e) for e in record.get("episodes_to_5pct_of_own_best", [])]
    reached = [to_float(e) for e in record.get("episodes_to_naf_threshold", [])]
    samples = record.get("samples")
    return Table2Row(
        tag,
        env_id,
        str(record.get("variant")),
        int(record.get("seeds", len(episodes))),
        int(samples) if isinstance(samples, (int, float)) else None,
        to_float(record.get("best_mean")),
        to_float(record.get("best_std")),
        episodes,
        reach_cell(reached) if reached else "n/a",
        False,
    )


def runs_row(tag: str, env_id: str, variant: str, curves: list[Curve], length: int | None, naf_threshold: float) -> Table2Row:
    """
    The same statistics as acceleration.aggregate, from a variant's run CSVs.

    :param tag: the result set
    :param env_id: its env
    :param variant: the variant
    :param curves: one curve per seed (real samples, evaluation returns)
    :param length: episode length in real steps (None: episodes are given in samples)
    :param naf_threshold: within 5% of plain NAF's mean best (NaN if unknown)
    :return: the row, marked as computed from the runs
    """
    divisor = length or 1
    bests = np.array([best_return(c) for c in curves])
    episodes = [steps_to_own_best(c) / divisor for c in curves]
    reached = [first_reaching(c, naf_threshold) / divisor for c in curves]
    return Table2Row(
        tag,
        env_id,
        variant,
        len(curves),
        int(curves[0].steps[-1]) if len(curves[0].steps) else None,
        float(np.mean(bests)),
        float(np.std(bests)),
        episodes,
        reach_cell(reached) if math.isfinite(naf_threshold) else "n/a",
        True,
    )


def acceleration_run_dir(entry: ResultSet, results_dir: str) -> str | None:
    """
    :param entry: a result set
    :param results_dir: the results folder
    :return: the runs folder of an acceleration-style set (the ``<tag>_<env>`` sets of one learned_models.py
        ``--tag`` share ``<tag>_runs/``)
    """
    candidates = [f"{entry.tag}_runs"]
    if entry.tag.startswith("learned_models_"):
        candidates.append(f"{entry.tag.rsplit('_', 1)[0]}_runs")
    for name in candidates:
        if os.path.isdir(os.path.join(results_dir, name)):
            return os.path.join(results_dir, name)
    return None


def table2_rows(entry: ResultSet, results_dir: str) -> list[Table2Row]:
    """
    :param entry: a set whose JSON has ``results`` records with a ``variant`` (acceleration.py, learned_models.py)
    :param results_dir: the results folder
    :return: the JSON's rows, then rows computed from the runs folder for variants the JSON has no record of
    """
    assert entry.data is not None
    settings = entry.data.get("settings", {})
    env_id = str(settings.get("env", ""))
    rows = [record_row(entry.tag, env_id, r) for r in entry.data["results"] if isinstance(r, dict)]
    run_dir = acceleration_run_dir(entry, results_dir)
    if run_dir is None or not env_id:
        return rows
    length = settings.get("episode_length") or episode_length(env_id)
    threshold = to_float(entry.data.get("naf_threshold"))
    known = {r.variant for r in rows}
    for variant, curves in acceleration_curves(run_dir, env_id).items():
        if variant not in known:
            rows.append(runs_row(entry.tag, env_id, variant, curves, length, threshold))
    return rows


def is_table2_set(entry: ResultSet) -> bool:
    """
    :param entry: a result set
    :return: whether the set's JSON holds acceleration-style per-variant records
    """
    results = (entry.data or {}).get("results")
    return isinstance(results, list) and any(isinstance(r, dict) and "variant" in r for r in results)


def table2_markdown(rows: list[Table2Row]) -> str:
    """
    :param rows: one set's Table 2 rows
    :return: the Table 2 form of one set's rows beside the paper's numbers
    """
    labels = variant_labels()
    naf = next((r for r in rows if r.variant == "naf"), None)
    naf_episodes = float(np.nanmedian(naf.episodes)) if naf and any(map(math.isfinite, naf.episodes)) else math.nan
    header = ["variant", "seeds", "real samples", "best return", "episodes to 5% of own best: median (per seed)"]
    header += ["/ plain NAF's", "reached plain NAF's threshold", "paper column", "paper best", "paper episodes"]
    header += ["paper / its plain NAF"]
    table = []
    for row in rows:
        domain = PAPER_TABLE2_DOMAIN.get(row.env)
        column = PAPER_TABLE2_COLUMN.get(row.variant)
        paper = PAPER_TABLE2.get(domain or "", {}).get(column or "")
        finite = [e for e in row.episodes if math.isfinite(e)]
        median = float(np.median(finite)) if finite else math.nan
        ratio = fmt(median / naf_episodes) if row.variant != "naf" and math.isfinite(naf_episodes) and naf_episodes > 0 else ""
        paper_ratio = ""
        if paper and domain and row.variant != "naf":
            paper_ratio = fmt(float(paper[1]) / float(PAPER_TABLE2[domain]["-"][1]))
        name = labels.get(row.variant, row.variant) + (" †" if row.from_runs else "")
        cells: list[Any] = [name, row.seeds, row.samples if row.samples is not None else "n/a"]
        cells += [f"{fmt(row.best_mean)} ± {fmt(row.best_std)}", median_episodes(row.episodes), ratio, row.reached_naf]
        cells += [f"{domain} {column}" if paper else "", paper[0] if paper else "", paper[1] if paper else "", paper_ratio]
        table.append(cells)
    return markdown_table(header, table)


def table2_section(sets: list[ResultSet], results_dir: str) -> str:
    """
    :param sets: all result sets
    :param results_dir: the results folder
    :return: the section's markdown, one table per acceleration-style set
    """
    lines = [
        "## 2. The paper's Table 2 form: model-based acceleration",
        "",
        "From the `results` records of `acceleration*.json` and `learned_models_*.json` (acceleration.py's aggregate): "
        "per variant, the best evaluation return (mean ± std over seeds of each seed's best) and the real episodes "
        "until the first evaluation within 5% of the seed's own best (real samples, MPC's and iLQG's included, / the "
        "episode length; median over seeds). '/ plain NAF's': that median over plain NAF's in the same set (the "
        "budgets may differ: see 'real samples'). 'reached plain NAF's threshold': seeds whose evaluation came within "
        "5% of plain NAF's mean best, with their median episodes. † : the JSON has no record of this variant; computed "
        "here from its runs folder with the same definitions (rerun the script with `--aggregate-only` to tabulate it).",
        "",
        f"Paper columns: {PAPER_TABLE2_SOURCE} (best test reward of the NAF policy; episodes to reach 5% of the best "
        "value; true dynamics; batch norm on, learning rate 1e-3, exploration size 0.3, per the appendix). The paper's "
        "numbers, as printed:",
        "",
    ]
    paper_rows = [
        [domain] + [f"{best} / {episodes}" for best, episodes in columns.values()] for domain, columns in PAPER_TABLE2.items()
    ]
    lines += [markdown_table(["domain", *PAPER_TABLE2["Reacher"]], paper_rows), ""]
    lines += [
        "The paper's reacher goes from 740 episodes (plain NAF) to 450 with imagination rollouts and 430 with ImR and "
        "MPC-0.5 mixed in; canada2d from 1970 to 570 and 140. Returns are on the paper's own domains and reward scales "
        "and are not comparable in absolute value: compare directions and episode ratios. The paper's results with "
        "learned models (main text, Sec. 5.3) are not in the repository, so the `learned_models_*` tables have no "
        "paper column.",
        "",
    ]
    found = [entry for entry in sets if is_table2_set(entry)]
    for entry in found:
        rows = table2_rows(entry, results_dir)
        env_id = str((entry.data or {}).get("settings", {}).get("env", "?"))
        domain = PAPER_TABLE2_DOMAIN.get(env_id)
        note = f" (paper: {domain})" if domain else " (not in the paper's Table 2)"
        if env_id == "Reacher-v5":
            note = " (paper: Reacher, its 3-DOF random-target reacher; this is Gymnasium's 2-DOF one)"
        lines += [f"### `{entry.tag}`: `{env_id}`{note}", "", table2_markdown(rows), ""]
    if not found:
        lines += ["No acceleration-style result set found.", ""]
    summaries = [entry for entry in sets if entry.tag.startswith("learned_models") and (entry.data or {}).get("speed_up")]
    for summary in summaries:
        assert summary.data is not None
        # the header learned_models.py wrote (older files: its five columns then)
        old_header = ["env", "NAF: median episodes", "ImR (true)", "ImR (TVLG)", "recovered"]
        header = summary.data.get("speed_up_header") or old_header
        samples = summary.data.get("settings", {}).get("samples", "?")
        lines += [
            f"Learned local models (`{summary.tag}.json`, {samples} real samples per run), speed-up over plain NAF in "
            "real episodes to its threshold:",
            "",
        ]
        lines += [markdown_table(header, summary.data["speed_up"]), ""]
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------------------------------
# Section 3: plots


def mean_std_curves(curves: list[Curve]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    :param curves: one curve per seed (evaluations at possibly different steps)
    :return: (steps, mean, std) over the seeds evaluated at each step (the union of the seeds' steps)
    """
    steps = np.array(sorted({int(s) for c in curves for s in c.steps}))
    table = np.full((len(curves), len(steps)), np.nan)
    for i, curve in enumerate(curves):
        table[i, np.searchsorted(steps, curve.steps.astype(int))] = curve.returns
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # columns with no finite value stay NaN
        return steps, np.nanmean(table, axis=0), np.nanstd(table, axis=0)


def plot_env(env_id: str, rows: list[Table1Row], path: str) -> None:
    """
    One figure of an env's learning curves, mean ± std across seeds, one line per (set, algorithm).

    :param env_id: the env
    :param rows: its Table 1 rows
    :param path: the PNG to write
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    several_sets = len({r.tag for r in rows}) > 1
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for row in rows:
        steps, mean, std = mean_std_curves(row.curves)
        name = label(row.algo) + (f" ({row.tag})" if several_sets else "")
        ax.plot(steps, mean, label=f"{name}, {len(row.curves)} seeds")
        ax.fill_between(steps, mean - std, mean + std, alpha=0.2)
    length = episode_length(env_id)
    ax.set_xlabel("env steps" + (f" (episodes of {length} steps)" if length else ""))
    ax.set_ylabel("evaluation return, mean ± std over seeds")
    ax.set_title(env_id)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110, metadata={"Software": None})
    plt.close(fig)


def plot_name(env_id: str) -> str:
    """
    :param env_id: the env
    :return: the file name of the combined plot of ``env_id``
    """
    return "report_" + re.sub(r"[^A-Za-z0-9.-]+", "_", env_id) + ".png"


def plots_section(rows: list[Table1Row], results_dir: str, out_dir: str, make_plots: bool) -> str:
    """
    :param rows: the Table 1 rows (their envs get a combined plot each)
    :param results_dir: the results folder (its PNGs are linked)
    :param out_dir: the page's folder: the combined plots are written there
    :param make_plots: whether to write the combined plots
    :return: the section's markdown
    """
    lines = ["## 3. Learning curves", ""]
    envs = sorted({r.env for r in rows})
    if envs:
        lines += ["Table 1 envs, every algorithm of section 1 in one figure per env (mean ± std across seeds):", ""]
    for env_id in envs:
        path = os.path.join(out_dir, plot_name(env_id))
        if make_plots:
            try:
                plot_env(env_id, [r for r in rows if r.env == env_id], path)
            except ImportError as error:
                lines += [f"- `{env_id}`: no plot, matplotlib missing ({error})"]
                continue
        lines += [f"![{env_id}]({relative(path, out_dir)})", ""] if os.path.exists(path) else [f"- `{env_id}`: no plot", ""]
    pngs = sorted(glob.glob(os.path.join(glob.escape(results_dir), "*.png")))
    pngs = [p for p in pngs if not os.path.basename(p).startswith("report_")]
    if pngs:
        lines += ["The benchmark scripts' own figures:", ""]
    for png in pngs:
        name = os.path.basename(png)
        lines += [
            f"**{name}**: {describe(os.path.splitext(name)[0], results_dir)}",
            "",
            f"![{name}]({relative(png, out_dir)})",
            "",
        ]
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------------------------------
# Section 4: differences from the paper


def reference_found(path: str, needle: str) -> bool:
    """
    :param path: a file, relative to the repository root
    :param needle: the string to find
    :return: whether the file ``path`` (relative to the repository root) contains ``needle``
    """
    try:
        with open(os.path.join(ROOT, path)) as file:
            return needle in file.read()
    except OSError:
        return False


def differences_section() -> str:
    """:return: the numbered list of differences from the paper, each with where it is in the code"""
    lines = [
        "## 4. Differences from the paper",
        "",
        "Every difference between this implementation (and its benchmark settings) and the paper that the code and "
        "docs establish; 'the paper' is the appendix in `shared/paper/` and DESIGN.md's summary of the main text. "
        "Maintained by hand in `benchmarks/report.py` (`DIFFERENCES`); each reference is checked against the file when "
        "the page is made.",
        "",
    ]
    for number, (text, references) in enumerate(DIFFERENCES, start=1):
        where = []
        for path, needle in references:
            mark = "" if reference_found(path, needle) else " **(reference not found: recheck this item)**"
            where.append(f"`{path}` ({code_span(needle)}){mark}")
        lines.append(f"{number}. {text} Where: {'; '.join(where)}.")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------------------------------------
# Sections 5 and 6: replication and the result sets


def make_recipe(target: str = "benchmarks") -> list[str]:
    """
    :param target: the Makefile target
    :return: the commands of a Makefile target (``$(PY)`` written as ``python``), empty without a Makefile
    """
    try:
        with open(os.path.join(ROOT, "Makefile")) as file:
            lines = file.read().splitlines()
    except OSError:
        return []
    commands, inside = [], False
    for line in lines:
        if re.match(rf"^{re.escape(target)}\s*:", line):
            inside = True
        elif inside and line.startswith("\t"):
            commands.append(line.strip().replace("$(PY)", "python"))
        elif inside:
            break
    return commands


def meta_of(entry: ResultSet) -> dict[str, Any]:
    """
    :param entry: a result set
    :return: the set's ``meta`` block ({} if none)
    """
    meta = (entry.data or {}).get("meta")
    return meta if isinstance(meta, dict) else {}


def machine_text(meta: dict[str, Any]) -> str:
    """
    :param meta: a result set's meta block
    :return: the recorded machine in one line
    """
    machine = meta.get("machine") or {}
    if not machine:
        return "not recorded"
    parts = [
        str(machine.get("cpu", "?")),
        f"{machine.get('cores', '?')} cores",
        f"torch threads {machine.get('torch_threads', '?')}",
    ]
    parts.append(f"device {machine.get('device', '?')}" + (f" ({machine['gpu']})" if "gpu" in machine else ""))
    if "workers" in machine:
        parts.append(f"{machine['workers']} worker processes")
    return ", ".join(parts)


def versions_text(meta: dict[str, Any]) -> str:
    """
    :param meta: a result set's meta block
    :return: the recorded package versions in one line
    """
    versions = meta.get("versions") or {}
    return ", ".join(f"{k} {v}" for k, v in versions.items()) if versions else "not recorded"


def replicate_section(sets: list[ResultSet]) -> str:
    """
    :param sets: all result sets
    :return: how to replicate: install, make targets, and each set's recorded command, commit, machine, versions
    """
    lines = [
        "## 5. How to replicate",
        "",
        "Install (a fresh clone): `make install` (creates `.venv` with PyTorch's CPU wheel and the package with its "
        'extras), or by hand `pip install torch==2.13.0 && pip install -e ".[plots]"` plus `rliable` for this page. '
        "Then `python benchmarks/report.py` rebuilds this page from `benchmarks/results/`.",
        "",
    ]
    recipe = make_recipe()
    if recipe:
        lines += ["`make benchmarks` runs:", "", "```bash", *recipe, "```", ""]
    lines += ["Each result set's recorded command (run from the repository root), commit, machine and versions:", ""]
    for entry in sets:
        meta = meta_of(entry)
        if not meta:
            continue
        lines += [
            f"**{entry.tag}** (commit {meta.get('git_commit') or 'not recorded'})",
            "",
            "```bash",
            str(meta.get("command", "")),
            "```",
            "",
        ]
        lines += [f"Machine: {machine_text(meta)}. Versions: {versions_text(meta)}.", ""]
    return "\n".join(lines)


def script_of(meta: dict[str, Any]) -> str:
    """
    :param meta: a result set's meta block
    :return: the benchmark script of the recorded command (``benchmarks/learning.py``), or ""
    """
    match = re.search(r"benchmarks/[\w.]+\.py", str(meta.get("command", "")))
    return match.group(0) if match else ""


def expected_runs(entry: ResultSet) -> list[str]:
    """
    :param entry: a result set
    :return: the run CSVs a learning.py set's settings name (envs x algos x seeds) that its runs folder lacks
    """
    settings = (entry.data or {}).get("settings") or {}
    if (
        entry.run_dir is None
        or not all(k in settings for k in ("envs", "algos", "seeds"))
        or not is_learning_runs(entry.run_dir)
    ):
        return []
    names = [
        f"{env.replace('/', '_')}_{algo}_seed{seed}.csv"
        for env in settings["envs"]
        for algo in settings["algos"]
        for seed in settings["seeds"]
    ]
    return [name for name in names if not os.path.exists(os.path.join(entry.run_dir, name))]


def table1_envs(sets: list[ResultSet]) -> set[str]:
    """
    :param sets: all result sets
    :return: the envs with learning.py runs of at least one Table 1 algorithm
    """
    envs = set()
    for entry in sets:
        if is_learning_runs(entry.run_dir):
            envs |= {env for env, algo in learning_curves(entry.run_dir) if algo in TABLE1_ALGOS}  # type: ignore[arg-type]
    return envs


def missing_lines(sets: list[ResultSet]) -> list[str]:
    """
    :param sets: all result sets
    :return: markdown list items: expected sets not found, unreadable JSONs, runs without a JSON, missing runs
    """
    tags = [entry.tag for entry in sets if entry.data is not None]
    items = []
    for pattern, text, command in EXPECTED_SETS:
        if not any(fnmatch.fnmatchcase(tag, pattern) for tag in tags):
            items.append(f"- `{pattern}` ({text}): not found. Command: {code_span(command)}")
    absent_table1 = [env for env in TABLE1_ENVS if env not in table1_envs(sets)]
    if absent_table1:
        envs = ", ".join(f"`{env}`" for env in absent_table1)
        items.append(f"- Table 1 runs on {envs}: not found. Command: {code_span(TABLE1_COMMAND)}")
    for entry in sets:
        if entry.error:
            items.append(f"- `{entry.tag}.json`: unreadable ({entry.error})")
        elif entry.data is None and entry.run_dir is not None:
            count = len(run_csvs(entry.run_dir))
            items.append(
                f"- `{entry.tag}_runs/`: {count} run CSVs but no `{entry.tag}.json` yet (runs in progress or not aggregated)"
            )
        absent = expected_runs(entry)
        if absent:
            shown = ", ".join(f"`{name}`" for name in absent[:6]) + (f" and {len(absent) - 6} more" if len(absent) > 6 else "")
            items.append(
                f"- `{entry.tag}`: {len(absent)} run(s) named in its settings are not in `{entry.tag}_runs/`: {shown}"
            )
    return items


def sets_section(sets: list[ResultSet], results_dir: str, out_dir: str) -> str:
    """
    :param sets: all result sets
    :param results_dir: the results folder
    :param out_dir: the page's folder (for links)
    :return: the table of contents of the result sets found, then what is missing
    """
    rows = []
    for entry in sets:
        meta = meta_of(entry)
        md = os.path.join(results_dir, entry.tag + ".md")
        name = f"[{entry.tag}]({relative(md, out_dir)})" if os.path.exists(md) else entry.tag
        command = code_span(str(meta["command"])) if meta.get("command") else "not recorded"
        rows.append(
            [
                name,
                describe(entry.tag, results_dir),
                script_of(meta),
                command,
                meta.get("git_commit") or "not recorded",
                meta.get("date") or "not recorded",
                ", ".join(entry.files),
            ]
        )
    lines = ["## 6. Result sets", ""]
    if rows:
        lines += [markdown_table(["set", "what it measures", "script", "command", "commit", "date", "files"], rows), ""]
    else:
        lines += ["No result files found.", ""]
    lines += ["The benchmarks' `meta` blocks record no date (hence 'not recorded').", "", "### Missing or incomplete", ""]
    missing = missing_lines(sets)
    lines += missing or ["Nothing: every expected result set is present."]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------------------------------------
# The page


def build_page(results_dir: str, out_path: str, reps: int = DEFAULT_REPS, make_plots: bool = True) -> str:
    """
    :param results_dir: the results folder to read
    :param out_path: where the page will be written (links are relative to its folder; the combined plots go there)
    :param reps: bootstrap replications of the IQM intervals
    :param make_plots: write the combined per-env plots
    :return: the page's markdown
    """
    out_dir = os.path.dirname(os.path.abspath(out_path))
    sets = find_result_sets(results_dir, exclude=(os.path.basename(out_path),))
    table1, rows = table1_section(sets, reps)
    parts = [
        "# sb3_naf results",
        "",
        "Generated by `python benchmarks/report.py` from the files in this folder; do not edit by hand. Gu et al. 2016, "
        "*Continuous Deep Q-Learning with Model-based Acceleration* (arXiv:1603.00748): the paper's Table 1 and "
        "Table 2 forms from this repository's runs (sections 1-2), the learning curves (3), every known difference "
        "from the paper (4), how to replicate (5), and the result sets found and missing (6).",
        "",
        table1,
        table2_section(sets, results_dir),
        plots_section(rows, results_dir, out_dir, make_plots),
        differences_section(),
        replicate_section(sets),
        sets_section(sets, results_dir, out_dir),
    ]
    return "\n".join(parts).rstrip("\n") + "\n"


def main(argv: list[str] | None = None) -> str:
    """
    :param argv: command-line arguments (default: ``sys.argv[1:]``)
    :return: the path of the page written
    """
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--results", default=RESULTS_DIR, help="the results folder to read")
    parser.add_argument("--out", default=None, help="the page to write [<results>/README.md]")
    parser.add_argument("--reps", type=int, default=DEFAULT_REPS, help="bootstrap replications of the IQM intervals")
    parser.add_argument("--no-plots", action="store_true", help="do not write the combined per-env plots")
    args = parser.parse_args(argv)
    out = args.out or os.path.join(args.results, "README.md")
    page = build_page(args.results, out, reps=args.reps, make_plots=not args.no_plots)
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    with open(out, "w") as file:
        file.write(page)
    print(f"wrote {out}")
    return out


if __name__ == "__main__":
    main()
