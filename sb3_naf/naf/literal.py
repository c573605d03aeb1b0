"""
The literal form ``NAF(env).learn()``: reading ``NAF(policy, env)`` as SB3's form or as an env alone, and what
``learn()`` without a budget says it runs.
"""

import difflib
import importlib
from typing import Any

import gymnasium as gym
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import maybe_make_env
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv
from stable_baselines3.common.vec_env import VecEnv

from sb3_naf.common import zoo_defaults


def progress_bar_available() -> bool:
    """Whether SB3's ``progress_bar=True`` can run: its ``ProgressBarCallback`` needs both tqdm and rich."""
    try:
        importlib.import_module("tqdm.rich")
        importlib.import_module("rich")
    except ImportError:
        return False
    return True


def resolve_policy_and_env(
    policy_aliases: dict[str, type[BasePolicy]], policy: Any, env: Any, verbose: int, init_setup_model: bool
) -> tuple[str | type[BasePolicy], GymEnv | str | None, bool]:
    """
    Read ``NAF(policy, env)`` as SB3's form or as the literal ``NAF(env)``; refuse what is ambiguous.

    :param policy_aliases: the algorithm's policy names (``NAF.policy_aliases``)
    :param policy: first argument: a policy alias or class, or an env (id, ``gym.Env``, ``VecEnv``)
    :param env: second argument: an env, an env id or ``None``
    :param verbose: verbosity, for making an env from its id
    :param init_setup_model: ``False`` in ``NAF.load``, which passes ``env=None`` and sets the env later
    :return: ``(policy, env, literal_form)``; in the literal form the env is made here (its observation space
        picks the policy)
    """
    aliases = ", ".join(repr(name) for name in policy_aliases)
    policy_is_env = isinstance(policy, (gym.Env, VecEnv)) or (
        isinstance(policy, str) and policy not in policy_aliases and policy in gym.envs.registry
    )
    env_is_alias = isinstance(env, str) and env in policy_aliases
    if policy_is_env or env_is_alias:
        if env_is_alias:
            raise ValueError(
                f"NAF got the policy {env!r} as env: the arguments are in the wrong order, "
                f"write NAF({env!r}, env) (or NAF(env) alone for MlpPolicy)"
            )
        if env is not None:
            raise ValueError(
                f"NAF got two envs, policy={policy!r} and env={env!r}: pass one, either alone as NAF(env) "
                "(MlpPolicy) or with a policy as NAF('MlpPolicy', env)"
            )
        made_env = maybe_make_env(policy, verbose)
        dict_obs = isinstance(made_env.observation_space, spaces.Dict)
        return ("MultiInputPolicy" if dict_obs else "MlpPolicy"), made_env, True
    if isinstance(policy, str) and policy not in policy_aliases:
        # Neither a policy alias nor a registered env id: point to the nearest of both.
        close = difflib.get_close_matches(policy, [*policy_aliases, *gym.envs.registry], n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        if env is not None:
            raise ValueError(
                f"Policy {policy} unknown{hint}: NAF's policies are {aliases} or a NAFPolicy subclass. "
                "To train on a registered env with MlpPolicy, pass the env alone: NAF(env), e.g. NAF('Reacher-v5')"
            )
        raise ValueError(
            f"{policy!r} is neither a NAF policy ({aliases}) nor a registered Gymnasium env id{hint}. "
            "For another package's envs, register them first (e.g. `import gymnasium_robotics` and "
            "`gym.register_envs(gymnasium_robotics)`), then NAF('FetchReach-v4', ...)"
        )
    if env is None and init_setup_model:
        name = repr(policy) if isinstance(policy, str) else getattr(policy, "__name__", repr(policy))
        raise ValueError(
            f"NAF({name}) needs an env to build the networks: NAF({name}, env), " "or the env alone, NAF(env), for MlpPolicy"
        )
    return policy, env, False


def announce_default_budget(model: Any, total_timesteps: int) -> None:
    """
    ``learn()`` without a budget says what it runs, in the literal form ``NAF(env)`` or with ``verbose >= 1`` (to
    stdout, also when it is not a terminal): the budget and where it comes from, the updates per env step and
    torch's threads. A known env id brings the budget of ``zoo_configs/naf.yml`` only, not the rest of its entry.

    :param model: the algorithm (its ``env`` and ``gradient_steps`` are read)
    :param total_timesteps: the budget ``learn()`` runs
    """
    assert model.env is not None
    spec = model.env.get_attr("spec", indices=[0])[0]
    env_id = spec.id if spec is not None else None
    source = (
        "zoo_configs/naf.yml's n_timesteps"
        if env_id in zoo_defaults.NAF_N_TIMESTEPS
        else f"the fallback for envs without a zoo entry ({zoo_defaults.FALLBACK_TOTAL_TIMESTEPS})"
    )
    threads = th.get_num_threads()
    advice = (
        f"; torch uses {threads} threads: torch.set_num_threads(1) is often faster for networks this small"
        if threads > 1
        else ""
    )
    print(
        f"NAF: {total_timesteps} env steps on {env_id or type(model.env).__name__} ({source}; only the budget, "
        f"not the zoo entry's other hyperparameters), {model.gradient_steps} gradient steps per env step{advice}. "
        "Pass total_timesteps to learn() to change it.",
        flush=True,
    )
