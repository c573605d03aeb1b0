"""
rl-zoo3's script that runs a trained agent, with NAF: ``python -m sb3_naf.enjoy --algo naf --env Pendulum-v1 -f logs``
(console script ``sb3-naf-enjoy``).

Every rl-zoo3 flag works as in ``python -m rl_zoo3.enjoy``: this is rl-zoo3's own ``enjoy()``, run with an
algorithm table that has ``naf`` too (a private copy of ``rl_zoo3.enjoy``, :func:`sb3_naf.zoo.rl_zoo3_function`:
rl-zoo3's ``ALGOS`` is not modified), and the ``sb3_naf/`` envs are registered. The run's saved config
(``<run>/<env>/config.yml``, ``args.yml``) is read, as rl-zoo3 does.
"""

from collections.abc import Callable

from sb3_naf.zoo import NAFExperimentManager, command_line, import_env_packages, rl_zoo3_function


def main(argv: list[str] | None = None) -> None:
    """
    Run a trained agent as rl-zoo3 does.

    :param argv: rl-zoo3 enjoy arguments (``None``: ``sys.argv[1:]``)
    """
    import_env_packages()
    try:
        enjoy: Callable[[], None] = rl_zoo3_function("rl_zoo3.enjoy", "enjoy", ALGOS=NAFExperimentManager.algorithms())
    except ModuleNotFoundError as error:  # rl-zoo3's enjoy imports its Hugging Face hub helpers (requests, ...)
        package = (error.name or "").split(".")[0]
        raise ModuleNotFoundError(
            f"rl-zoo3's enjoy needs {package!r}: pip install 'sb3_naf[zoo]' (or pip install {package})", name=error.name
        ) from error

    with command_line("sb3_naf.enjoy", argv):
        enjoy()


if __name__ == "__main__":
    main()
