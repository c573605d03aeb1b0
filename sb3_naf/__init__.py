"""
sb3_naf: Normalized Advantage Functions (Gu et al., ICML 2016) for Stable-Baselines3.

``NAF("Reacher-v5").learn()`` trains NAF on a Gymnasium env with its default budget; SB3's
``NAF("MlpPolicy", env, ...).learn(total_timesteps)`` works as for any SB3 algorithm.
"""

import os

from sb3_naf import envs  # noqa: F401  (registers the sb3_naf/ Gymnasium envs)
from sb3_naf.common.noise import PrecisionOUNoise
from sb3_naf.naf import NAF, CnnPolicy, MlpPolicy, MultiInputPolicy, NAFPolicy

# Read version from file
version_file = os.path.join(os.path.dirname(__file__), "version.txt")
with open(version_file) as file_handler:
    __version__ = file_handler.read().strip()

__all__ = ["NAF", "CnnPolicy", "MlpPolicy", "MultiInputPolicy", "NAFPolicy", "PrecisionOUNoise", "__version__"]
