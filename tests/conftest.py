"""Shared settings and fixtures of the sb3_naf test suite."""

import os

# Headless rendering: EGL works on CPU machines, osmesa does not, and MuJoCo's default (GLFW) aborts the process
# without a display instead of raising. Set before anything imports mujoco's renderer.
os.environ.setdefault("MUJOCO_GL", "egl")
# One BLAS thread, set before numpy loads OpenBLAS: on a busy 2-core machine threaded BLAS makes the TVLG fits' small
# matrix products about 13x slower (oversubscription).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
# One OpenMP (torch intra-op) thread, inherited by the tests' subprocesses (python -m sb3_naf.train): two such workers
# with torch's default threads on 2 cores run about 6x slower (35 s against 6 s).
os.environ.setdefault("OMP_NUM_THREADS", "1")

import gymnasium as gym
import numpy as np
import pytest
import torch as th

# One thread: the suite runs on small CPU machines, where intra-op threads only add contention.
th.set_num_threads(1)

#: Small, fast NAF settings shared by the run/save/load tests.
SMALL_KWARGS = {
    "learning_starts": 50,
    "batch_size": 32,
    "buffer_size": 10_000,
    "gradient_steps": 1,
    "policy_kwargs": {"net_arch": [32, 32]},
}


@pytest.fixture
def small_kwargs():
    """A fresh copy of :data:`SMALL_KWARGS` (tests may modify it)."""
    kwargs = dict(SMALL_KWARGS)
    kwargs["policy_kwargs"] = dict(SMALL_KWARGS["policy_kwargs"])
    return kwargs


@pytest.fixture
def pendulum_env():
    """Pendulum-v1 with 50-step episodes (so that a few hundred steps contain finished episodes)."""
    env = gym.make("Pendulum-v1", max_episode_steps=50)
    yield env
    env.close()


@pytest.fixture
def randomize_params():
    """A function adding Gaussian noise to every parameter of a module, so that mu, V and L are far from
    their near-constant initialisation (mu ~ 0, L ~ I)."""

    def _randomize(module: th.nn.Module, scale: float = 0.5, seed: int = 0) -> None:
        gen = th.Generator().manual_seed(seed)
        with th.no_grad():
            for param in module.parameters():
                param.add_(scale * th.randn(param.shape, generator=gen))

    return _randomize


@pytest.fixture
def obs_batch():
    """A function ``(space, n, seed) -> tensor`` of ``n`` observations sampled from a Box space."""

    def _sample(space: gym.spaces.Box, n: int = 16, seed: int = 0) -> th.Tensor:
        rng = np.random.default_rng(seed)
        low = np.maximum(space.low, -3.0)
        high = np.minimum(space.high, 3.0)
        return th.as_tensor(rng.uniform(low, high, size=(n, *space.shape)).astype(np.float32))

    return _sample
