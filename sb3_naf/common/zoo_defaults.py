"""
The values of the top-level ``zoo_configs/`` that the installed package reads at run time.

``zoo_configs/`` sits beside the package, not in it, so a built wheel does not carry it: what ``NAF.learn()`` needs
from it is copied here. ``tests/test_literal_api.py`` checks this copy against ``zoo_configs/naf.yml``, so the two
cannot drift: change the file, run the test, paste the table its failure message prints.
"""

#: ``n_timesteps`` of every env in ``zoo_configs/naf.yml``: what ``NAF.learn()`` trains for without ``total_timesteps``.
NAF_N_TIMESTEPS: dict[str, int] = {
    "Pendulum-v1": 10_000,
    "Reacher-v5": 30_000,
    "sb3_naf/Canada2d-v0": 100_000,
    "sb3_naf/Peg-v0": 20_000,
    "sb3_naf/CartpoleSwingup-v0": 20_000,
    "sb3_naf/Reacher3FixedTarget-v0": 20_000,
    "InvertedPendulum-v5": 100_000,
    "HalfCheetah-v5": 1_000_000,
    "Swimmer-v5": 1_000_000,
    "Walker2d-v5": 1_000_000,
    "Ant-v5": 1_000_000,
    "sb3_naf/Reacher3-v0": 200_000,
    "sb3_naf/Gripper-v0": 200_000,
    "sb3_naf/GripperM-v0": 200_000,
    "sb3_naf/Swimmer6-v0": 300_000,
    "sb3_naf/AntTarget-v0": 1_000_000,
    "FetchReach-v4": 20_000,
}

#: ``NAF.learn()``'s budget for an env without an entry in :data:`NAF_N_TIMESTEPS` [sb3_naf: 100k env steps]:
#: an env nobody tuned NAF for is usually harder than the tuned ones (10k and 30k steps), and rl-zoo's TD3/SAC budgets
#: for MuJoCo tasks are 1M. 100k, ten times the smallest tuned budget and a tenth of rl-zoo's, is enough to see
#: whether NAF learns a small task at all, in one CPU run. Pass ``total_timesteps`` for anything else.
FALLBACK_TOTAL_TIMESTEPS = 100_000


def default_total_timesteps(env_id: str | None) -> int:
    """
    The training budget for ``env_id``: its ``n_timesteps`` in ``zoo_configs/naf.yml``, else
    :data:`FALLBACK_TOTAL_TIMESTEPS`.

    :param env_id: a Gymnasium env id (``EnvSpec.id``), or ``None`` for an env without a registered spec
    :return: number of env steps
    """
    if env_id is None:
        return FALLBACK_TOTAL_TIMESTEPS
    return NAF_N_TIMESTEPS.get(env_id, FALLBACK_TOTAL_TIMESTEPS)
