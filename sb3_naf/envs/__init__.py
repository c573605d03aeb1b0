"""
The paper's task domains (appendix Table 1) as Gymnasium MuJoCo environments, registered under ``sb3_naf/`` when
``sb3_naf`` is imported (also through rl-zoo's ``--gym-packages sb3_naf``).

The paper's Cheetah and Walker2d are Gymnasium's ``HalfCheetah-v5`` and ``Walker2d-v5`` (see :data:`PAPER_DOMAINS`).
"""

import gymnasium as gym

from sb3_naf.envs.base import STATE_SPEC, NAFMujocoEnv

#: env id -> (entry point, horizon in env steps)
ENV_SPECS: dict[str, tuple[str, int]] = {
    "sb3_naf/CartpoleSwingup-v0": ("sb3_naf.envs.cartpole_swingup:CartpoleSwingupEnv", 200),
    "sb3_naf/Reacher3-v0": ("sb3_naf.envs.reacher3:Reacher3Env", 100),
    "sb3_naf/Peg-v0": ("sb3_naf.envs.peg:PegEnv", 100),
    "sb3_naf/Gripper-v0": ("sb3_naf.envs.gripper:GripperEnv", 200),
    "sb3_naf/GripperM-v0": ("sb3_naf.envs.gripper:GripperMEnv", 200),
    "sb3_naf/Canada2d-v0": ("sb3_naf.envs.canada2d:Canada2dEnv", 100),
    "sb3_naf/Swimmer6-v0": ("sb3_naf.envs.swimmer6:Swimmer6Env", 300),
    "sb3_naf/AntTarget-v0": ("sb3_naf.envs.ant_target:AntTargetEnv", 500),
}

#: env id -> (entry point, horizon, constructor arguments): variants of the domains above
VARIANT_SPECS: dict[str, tuple[str, int, dict]] = {
    # the fixed-target Reacher of the paper's local-linear-model experiments (Sec. 5.3): a fixed target, joints from
    # 0 +- 0.1 rad at rest (a low-variance initial state)
    "sb3_naf/Reacher3FixedTarget-v0": (
        "sb3_naf.envs.reacher3:Reacher3Env",
        100,
        {"target": (0.05, 0.2), "start_noise": 0.1},
    ),
}

#: the paper's domain name -> Gymnasium env id
PAPER_DOMAINS: dict[str, str] = {
    "Cartpole": "sb3_naf/CartpoleSwingup-v0",
    "Reacher": "sb3_naf/Reacher3-v0",
    "Peg": "sb3_naf/Peg-v0",
    "Gripper": "sb3_naf/Gripper-v0",
    "GripperM": "sb3_naf/GripperM-v0",
    "Canada2d": "sb3_naf/Canada2d-v0",
    "Cheetah": "HalfCheetah-v5",
    "Swimmer6": "sb3_naf/Swimmer6-v0",
    "Ant": "sb3_naf/AntTarget-v0",
    "Walker2d": "Walker2d-v5",
}


def register_envs() -> None:
    """Register the ``sb3_naf/`` envs with Gymnasium (idempotent)."""
    for env_id, (entry_point, horizon) in ENV_SPECS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry_point, max_episode_steps=horizon)
    for env_id, (entry_point, horizon, kwargs) in VARIANT_SPECS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry_point, max_episode_steps=horizon, kwargs=kwargs)


register_envs()

__all__ = ["ENV_SPECS", "PAPER_DOMAINS", "STATE_SPEC", "VARIANT_SPECS", "NAFMujocoEnv", "register_envs"]
