"""
Section 4 of the results page: every known difference from the paper (``DIFFERENCES``, maintained by hand here), each
with where it is in the code; each reference is checked against its file when the page is made.
"""

import os

from .formatting import code_span
from .settings import ROOT

#: Every difference between this implementation (and its benchmarks) and the paper that the code and docs establish.
#: Each item: the text and where it is, as (path relative to the repository root, a string found in that file);
#: differences_section checks each string is still there and flags the item when it is not (tests/test_report.py
#: fails then).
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
            ("benchmarks/common.py", 'ilqg_kwargs={"alphas": 10 ** np.linspace(0, -3, 5)}, fd_method="forward"'),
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
        "Maintained by hand in `benchmarks/reporting/differences.py` (`DIFFERENCES`); each reference is checked against "
        "the file when the page is made.",
        "",
    ]
    for number, (text, references) in enumerate(DIFFERENCES, start=1):
        where = []
        for path, needle in references:
            mark = "" if reference_found(path, needle) else " **(reference not found: recheck this item)**"
            where.append(f"`{path}` ({code_span(needle)}){mark}")
        lines.append(f"{number}. {text} Where: {'; '.join(where)}.")
    return "\n".join(lines) + "\n"
