"""
What the results page reports on: the folders, the bootstrap settings, the paper's Table 1 and Table 2 numbers and how
this repository's runs map onto them, and the result sets the benchmarks are expected to produce.
"""

import os

BENCHMARKS_DIR = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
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
        "acceleration_cheetah",
        "the paper's Table 2 form on HalfCheetah-v5 (its Cheetah row, l = 5)",
        "python benchmarks/acceleration.py --env HalfCheetah-v5 --tag acceleration_cheetah --rollout-length 5",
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
    (
        "learned_models_peg_reward",
        "Algorithm 2 with learned local models on Peg with its reward on observations (no quadratic reward fit)",
    ),
    (
        "learned_models_anchor",
        "Algorithm 2 with learned local models, TVLG imagination anchored on the recorded trajectories (8000 samples)",
    ),
    ("mbpo_ip", "MBPO's recipe with MBPO's own InvertedPendulum config against SAC"),
    ("model_error_*", "a learned model's imagined rollouts against the true simulator, and the Bellman targets"),
    ("learned_models_*", "the paper's Table 2 form with learned local models on one env"),
    ("canada2d_noise", "plain NAF on Canada2d at the paper's 200k steps with Gaussian noise 0.1 (one seed)"),
    ("canada2d_bn", "plain NAF on Canada2d with batch normalisation, the paper's Table 2 setting (one seed)"),
    (
        "canada2d_behaviour*",
        "what plain NAF's training episodes and greedy policy do on Canada2d (strikes, touches, distances)",
    ),
    (
        "acceleration_reeval",
        "Reacher-v5's plain NAF and NN-ensemble rows rerun with the best and final policies re-evaluated",
    ),
    ("tvlg_fit_*", "the TVLG fit's held-out open-loop error on plain NAF's episodes, by fit variant and input distance"),
)
