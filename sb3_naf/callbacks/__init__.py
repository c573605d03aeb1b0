"""SB3 callbacks that add model-based experience (MPC episodes, imagination rollouts) to an algorithm's replay data."""

from sb3_naf.callbacks.imagination import ImaginationRolloutCallback
from sb3_naf.callbacks.mpc_episodes import MPCEpisodeCallback, default_mpc_factory

__all__ = ["ImaginationRolloutCallback", "MPCEpisodeCallback", "default_mpc_factory"]
