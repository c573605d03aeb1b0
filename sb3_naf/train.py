"""
rl-zoo3's training script with NAF: ``python -m sb3_naf.train --algo naf --env Pendulum-v1`` (console script
``sb3-naf-train``).

Every rl-zoo3 flag works as in ``python -m rl_zoo3.train``; in addition ``--algo naf`` is known, the ``sb3_naf/``
envs are registered, and ``-conf`` / ``--conf-file`` defaults to the packaged ``sb3_naf/zoo_configs/naf.yml`` for
``--algo naf`` (:func:`sb3_naf.zoo.default_config_path`). The sb3_naf hyperparameter keys are described in
:mod:`sb3_naf.zoo`. Runs are written as rl-zoo3 writes them: ``<log folder>/naf/<env>_<run id>/``, with ``/`` in
env ids replaced by ``-`` (``sb3_naf/Peg-v0`` -> ``sb3_naf-Peg-v0_1``).
"""

import sys

from sb3_naf.zoo import command_line, register, with_default_config


def main(argv: list[str] | None = None) -> None:
    """
    Train as rl-zoo3 does.

    :param argv: rl-zoo3 train arguments (``None``: ``sys.argv[1:]``)
    """
    register()
    from rl_zoo3.train import train

    with command_line("sb3_naf.train", argv) as args:
        sys.argv[1:] = with_default_config(args)
        train()


if __name__ == "__main__":
    main()
