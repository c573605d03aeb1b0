"""
rl-zoo3's video recorder with NAF: ``python -m sb3_naf.record_video --algo naf --env Pendulum-v1 -f logs -n 1000``
(console script ``sb3-naf-record-video``).

Every rl-zoo3 flag works as in ``python -m rl_zoo3.record_video``; ``--algo naf`` is known and the ``sb3_naf/``
envs are registered (rl-zoo3's recorder has no ``--gym-packages``). Headless machines need ``MUJOCO_GL=egl`` for
MuJoCo envs; Gymnasium's classic-control envs (Pendulum) render with pygame.

rl-zoo3's recorder is a script whose module-level code imports ``ALGOS`` by name, so ``naf`` is put into rl-zoo3's
``ALGOS`` for the length of the run and removed after (:func:`sb3_naf.zoo.rl_zoo3_algorithms_added`), the one
place where sb3_naf touches an rl-zoo3 table.
"""

import runpy

from sb3_naf.zoo import NAFExperimentManager, command_line, import_env_packages, rl_zoo3_algorithms_added


def main(argv: list[str] | None = None) -> None:
    """
    Record a video of a trained agent as rl-zoo3 does.

    :param argv: rl-zoo3 record_video arguments (``None``: ``sys.argv[1:]``)
    """
    import_env_packages()
    with command_line("sb3_naf.record_video", argv), rl_zoo3_algorithms_added(NAFExperimentManager.extra_algorithms):
        # rl-zoo3's recorder is a script (its code runs under ``if __name__ == "__main__"``)
        runpy.run_module("rl_zoo3.record_video", run_name="__main__", alter_sys=False)


if __name__ == "__main__":
    main()
