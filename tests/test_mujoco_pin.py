"""
The MuJoCo pin of setup.cfg: the installed mujoco is in the declared range, and in that range both Gymnasium's
MuJoCo v5 envs and gymnasium-robotics' Fetch envs (which fail on mujoco >= 3.12) reset and step.
"""

import configparser
import importlib
import importlib.metadata
import pathlib
import warnings

import gymnasium as gym
import numpy as np
import pytest
from packaging.requirements import Requirement
from packaging.version import Version

SETUP_CFG = pathlib.Path(__file__).resolve().parents[1] / "setup.cfg"


def install_requires() -> dict[str, Requirement]:
    parser = configparser.ConfigParser()
    parser.read(SETUP_CFG)
    lines = parser["options"]["install_requires"].splitlines()
    requirements = [Requirement(line.strip()) for line in lines if line.strip() and not line.strip().startswith("#")]
    return {req.name.lower(): req for req in requirements}


def test_mujoco_version_in_declared_range():
    requirements = install_requires()
    assert "mujoco" in requirements, f"setup.cfg declares no mujoco requirement: {sorted(requirements)}"
    specifier = requirements["mujoco"].specifier
    assert len(specifier) > 0, "the mujoco requirement should be pinned to a range"
    installed = Version(importlib.metadata.version("mujoco"))
    assert specifier.contains(installed), f"mujoco {installed} is outside setup.cfg's range {specifier}"
    import mujoco

    assert Version(mujoco.__version__) == installed


def test_pin_excludes_mujoco_3_12():
    # The reason for the upper bound (see the comment in setup.cfg)
    specifier = install_requires()["mujoco"].specifier
    assert not specifier.contains(Version("3.12.0"))


def test_mujoco_rollout_exists():
    rollout = importlib.import_module("mujoco.rollout")
    assert callable(rollout.rollout)


@pytest.mark.parametrize("env_id", ["Reacher-v5", "HalfCheetah-v5"])
def test_gymnasium_mujoco_envs(env_id):
    env = gym.make(env_id)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs.astype(env.observation_space.dtype))
    env.action_space.seed(0)
    for _ in range(5):
        obs, reward, _, _, _ = env.step(env.action_space.sample())
        assert np.all(np.isfinite(obs)) and np.isfinite(reward)
    env.close()


def fetch_env_ids() -> list[str]:
    try:
        gymnasium_robotics = importlib.import_module("gymnasium_robotics")
    except ImportError:
        return []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gym.register_envs(gymnasium_robotics)
    ids = []
    for task in ("FetchReach", "FetchPush"):
        versions = sorted(
            (env_id for env_id in gym.registry if env_id.startswith(f"{task}-v")),
            key=lambda env_id: int(env_id.split("-v")[1]),
        )
        if versions:
            ids.append(versions[-1])
    return ids


@pytest.mark.parametrize("task", ["FetchReach", "FetchPush"])
def test_fetch_envs(task):
    pytest.importorskip("gymnasium_robotics", reason="gymnasium-robotics is not installed (extra 'robotics')")
    env_ids = [env_id for env_id in fetch_env_ids() if env_id.startswith(f"{task}-v")]
    assert env_ids, f"gymnasium_robotics registers no {task} env"
    env = gym.make(env_ids[0])
    # mujoco >= 3.12 fails here with an AssertionError in set_joint_qpos
    obs, _ = env.reset(seed=0)
    assert set(obs) == {"observation", "achieved_goal", "desired_goal"}
    env.action_space.seed(0)
    for _ in range(5):
        obs, reward, _, _, info = env.step(env.action_space.sample())
        assert np.all(np.isfinite(obs["observation"])) and np.isfinite(reward)
        assert "is_success" in info
    env.close()
