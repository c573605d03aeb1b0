"""
rl-zoo3's video recorder with NAF: ``python -m sb3_naf.record_video --algo naf --env Pendulum-v1 -f logs -n 1000``
(console script ``sb3-naf-record-video``).

Every rl-zoo3 flag works as in ``python -m rl_zoo3.record_video``; ``--algo naf`` is known and the ``sb3_naf/``
envs are registered (rl-zoo3's recorder has no ``--gym-packages``). Headless machines need ``MUJOCO_GL=egl`` for
MuJoCo envs; Gymnasium's classic-control envs (Pendulum) render with pygame.
"""

import runpy

from sb3_naf.zoo import command_line, register


def main(argv: list[str] | None = None) -> None:
    """
    Record a video of a trained agent as rl-zoo3 does.

    :param argv: rl-zoo3 record_video arguments (``None``: ``sys.argv[1:]``)
    """
    register()
    with command_line("sb3_naf.record_video", argv):
        # rl-zoo3's recorder is a script (its code runs under ``if __name__ == "__main__"``)
        runpy.run_module("rl_zoo3.record_video", run_name="__main__", alter_sys=False)


if __name__ == "__main__":
    main()
