"""SB3 callbacks that add model-based experience to an off-policy algorithm's replay data."""

from sb3_naf.callbacks.mpc_episodes import MPCEpisodeCallback, default_mpc_factory

__all__ = ["MPCEpisodeCallback", "default_mpc_factory"]
