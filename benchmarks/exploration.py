"""
NAF-P exploration benchmark (issue: PrecisionOUNoise): NAF with PrecisionOUNoise vs OU vs Gaussian noise of the
same ``sigma``, equal env-step budgets, 3 seeds, on Reacher-v5 and Swimmer-v5.

The runs, evaluation and outputs are those of ``benchmarks/learning.py`` (same options), with the noise variants
of ``benchmarks/configs/naf_{precision,ou,normal}.yml`` and the result files ``exploration.*``:

    python benchmarks/exploration.py
    python benchmarks/exploration.py --envs sb3_naf/Canada2d-v0 sb3_naf/Swimmer6-v0 --eval-episodes 10 \
        --tag exploration_domains
    python benchmarks/exploration.py --envs Reacher-v5 --seeds 0 --timesteps 3000 --out /tmp/bench   # smoke run
"""

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import learning

if __name__ == "__main__":
    defaults = ["--algos", "naf_precision", "naf_ou", "naf_normal", "--envs", "Reacher-v5", "Swimmer-v5"]
    defaults += ["--reference", "naf_ou"]  # the table's "final >=" column: NAF-P against OU noise with Gaussian innovations
    learning.main(defaults + sys.argv[1:], description=__doc__ or "", tag="exploration")
