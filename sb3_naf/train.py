"""
rl-zoo3's training script with NAF: ``python -m sb3_naf.train --algo naf --env Pendulum-v1`` (console script
``sb3-naf-train``).

Every rl-zoo3 flag works as in ``python -m rl_zoo3.train``: this is rl-zoo3's own ``train()``, run with
:class:`sb3_naf.zoo.NAFExperimentManager` and an ``--algo`` table that has ``naf`` too (a private copy of
``rl_zoo3.train``, :func:`sb3_naf.zoo.rl_zoo3_function`: rl-zoo3's module, classes and tables are not modified).
The ``sb3_naf/`` envs are registered, and ``-conf`` / ``--conf-file`` defaults to the packaged
``sb3_naf/zoo_configs/naf.yml`` for ``--algo naf`` (:func:`sb3_naf.zoo.default_config_path`). The sb3_naf
hyperparameter keys are described in :mod:`sb3_naf.zoo`. Runs are written as rl-zoo3 writes them:
``<log folder>/naf/<env>_<run id>/``, with ``/`` in env ids replaced by ``-`` (``sb3_naf/Peg-v0`` ->
``sb3_naf-Peg-v0_1``).
"""

import sys

from sb3_naf.zoo import NAFExperimentManager, command_line, import_env_packages, rl_zoo3_function, with_default_config


def main(argv: list[str] | None = None) -> None:
    """
    Train as rl-zoo3 does.

    :param argv: rl-zoo3 train arguments (``None``: ``sys.argv[1:]``)
    """
    # rl-zoo3's train() checks --env against Gymnasium's registry before it imports --gym-packages' modules
    import_env_packages()
    train = rl_zoo3_function(
        "rl_zoo3.train", "train", ExperimentManager=NAFExperimentManager, ALGOS=NAFExperimentManager.algorithms()
    )
    with command_line("sb3_naf.train", argv) as args:
        sys.argv[1:] = with_default_config(args)
        train()


if __name__ == "__main__":
    main()
