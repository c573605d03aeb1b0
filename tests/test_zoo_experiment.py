"""
``sb3_naf.zoo.build_experiment``, the way the benchmarks build their models: rl-zoo3's own parsing of a
hyperparameter file (``normalize``, ``n_envs``, ``env_wrapper``, ``frame_stack``, ``callback``, ``lin_`` schedules,
``train_freq: [1, "episode"]``), the same model as rl-zoo3's ``ExperimentManager.setup_experiment``, and a benchmark
run from such a file.
"""

import argparse
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch as th
from rl_zoo3.exp_manager import ExperimentManager
from rl_zoo3.wrappers import TimeFeatureWrapper
from stable_baselines3.common.callbacks import BaseCallback, StopTrainingOnMaxEpisodes
from stable_baselines3.common.type_aliases import TrainFrequencyUnit
from stable_baselines3.common.vec_env import VecFrameStack, VecNormalize

from sb3_naf import NAF, zoo

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

#: every key the issue names, on a small NAF
FULL_ENTRY = """\
Pendulum-v1:
  n_timesteps: 200
  policy: 'MlpPolicy'
  n_envs: 2
  normalize: "dict(norm_obs=True, norm_reward=False)"
  env_wrapper:
    - rl_zoo3.wrappers.TimeFeatureWrapper:
        max_steps: 200
  learning_rate: lin_1e-3
  train_freq: [4, "step"]
  learning_starts: 50
  batch_size: 16
  noise_type: 'normal'
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=[16])"
  callback:
    - stable_baselines3.common.callbacks.StopTrainingOnMaxEpisodes:
        max_episodes: 1000

# SB3 trains once per episode only with one env, and its off-policy algorithms store VecNormalize's original
# observations, which are not stacked (TD3 fails the same way with normalize + frame_stack): frame_stack here
MountainCarContinuous-v0:
  frame_stack: 2
  n_timesteps: 120
  policy: 'MlpPolicy'
  env_wrapper:
    - gymnasium.wrappers.TimeLimit:
        max_episode_steps: 30
  train_freq: [1, "episode"]
  gradient_steps: -1
  learning_starts: 30
  batch_size: 16
  policy_kwargs: "dict(net_arch=[16])"
"""


def write(tmp_path: Path, text: str) -> str:
    path = tmp_path / "naf.yml"
    path.write_text(textwrap.dedent(text))
    return str(path)


def test_every_rl_zoo3_key_is_parsed(tmp_path: Path) -> None:
    experiment = zoo.build_experiment("naf", "Pendulum-v1", seed=1, config=write(tmp_path, FULL_ENTRY))
    model = experiment.model
    assert isinstance(model, NAF)
    assert experiment.n_timesteps == 200
    env = model.get_env()
    assert env is not None and env.num_envs == 2
    assert isinstance(env, VecNormalize) and env.norm_obs and not env.norm_reward
    assert env.observation_space.shape == (4,)  # the file's env_wrapper: Pendulum's 3 + rl-zoo3's time feature
    assert env.env_is_wrapped(TimeFeatureWrapper) == [True, True]
    assert callable(model.lr_schedule)
    assert model.lr_schedule(1.0) == pytest.approx(1e-3) and model.lr_schedule(0.5) == pytest.approx(5e-4)
    assert model.train_freq.unit == TrainFrequencyUnit.STEP and model.train_freq.frequency == 4
    assert len(experiment.callbacks) == 1 and isinstance(experiment.callbacks[0], BaseCallback)
    assert isinstance(experiment.callbacks[0], StopTrainingOnMaxEpisodes)
    assert experiment.hyperparams["learning_rate"] == "lin_1e-3"  # as rl-zoo3 saves it
    model.learn(experiment.n_timesteps, callback=experiment.callbacks)
    assert model.num_timesteps >= 200
    eval_env = experiment.make_eval_env(seed=5)
    assert isinstance(eval_env, VecNormalize) and not eval_env.training and not eval_env.norm_reward
    assert not (tmp_path / "naf").exists()  # no log folder


def test_train_freq_per_episode(tmp_path: Path) -> None:
    experiment = zoo.build_experiment("naf", "MountainCarContinuous-v0", seed=0, config=write(tmp_path, FULL_ENTRY))
    model = experiment.model
    assert model.train_freq.unit == TrainFrequencyUnit.EPISODE and model.train_freq.frequency == 1
    assert isinstance(model.get_env(), VecFrameStack) and model.observation_space.shape == (4,)  # 2 x 2
    model.learn(experiment.n_timesteps)
    # 4 episodes of 30 steps; updates after each of the 3 past learning_starts, as many as the episode's steps
    assert model.num_timesteps == 120 and model._n_updates == 90


@pytest.mark.parametrize(
    "algo, manager_class",
    [("naf", zoo.NAFExperimentManager), ("td3", zoo.NAFExperimentManager), ("td3", ExperimentManager)],
    ids=["naf", "td3", "td3-rl-zoo3"],
)
def test_same_model_as_rl_zoo3_setup_experiment(tmp_path: Path, algo: str, manager_class: type) -> None:
    """
    What the train script builds from the packaged file (same seed): the same parameters and noise. For TD3 also
    rl-zoo3's own ExperimentManager, which NAFExperimentManager.setup_experiment follows step for step.
    """
    th.manual_seed(123)  # the model seeds itself: whatever state the RNGs are in before does not matter
    config = str(Path(zoo.default_config_path()).with_name(f"{algo}.yml"))
    ours = zoo.build_experiment(algo, "sb3_naf/Peg-v0", seed=4, config=config).model
    manager = manager_class(
        argparse.Namespace(),
        algo,
        "sb3_naf/Peg-v0",
        str(tmp_path),
        eval_freq=-1,
        seed=4,
        verbose=0,
        config=config,
    )
    result = manager.setup_experiment()
    assert result is not None
    theirs = result[0]
    for a, b in zip(ours.policy.parameters(), theirs.policy.parameters(), strict=True):
        assert th.equal(a, b)
    assert type(ours.action_noise) is type(theirs.action_noise)
    np.testing.assert_array_equal(ours.action_noise._sigma, theirs.action_noise._sigma)
    assert ours.gradient_steps == theirs.gradient_steps and ours.learning_rate == theirs.learning_rate


def test_overrides_are_python_objects_after_parsing(tmp_path: Path) -> None:
    from sb3_naf.common.buffers import ImaginationReplayBuffer, paper_schedule

    experiment = zoo.build_experiment("naf", "Pendulum-v1", overrides=paper_schedule(2, 4))
    assert experiment.model.replay_buffer_class is ImaginationReplayBuffer
    assert experiment.model.gradient_steps == 2  # I, replacing the file's 1
    assert experiment.model.replay_buffer_kwargs["schedule"].imagined_per_real == 4


def test_bad_entry_names_key_and_file(tmp_path: Path) -> None:
    config = write(tmp_path, "Pendulum-v1:\n  n_timesteps: 10\n  policy: 'MlpPolicy'\n  learnin_rate: 0.1\n")
    with pytest.raises(ValueError, match=r"learnin_rate.*naf\.yml|naf\.yml.*learnin_rate"):
        zoo.build_experiment("naf", "Pendulum-v1", config=config)
    with pytest.raises(ValueError, match="Reacher-v5"):
        zoo.build_experiment("naf", "Reacher-v5", config=config)


def test_benchmark_run_reads_the_file_through_rl_zoo3(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """benchmarks/learning.py on a file with normalize, n_envs, a wrapper, frame_stack and a callback."""
    import learning

    folder = tmp_path / "configs"
    folder.mkdir()
    (folder / "naf_full.yml").write_text(FULL_ENTRY)
    monkeypatch.setattr(learning, "CONFIG_DIRS", (str(folder),))
    path = learning.run_one("Pendulum-v1", "naf_full", 0, 200, 100, 2, str(tmp_path / "runs"))
    rows = Path(path).read_text().splitlines()
    assert rows[0].startswith("env,algo,seed,timesteps")
    assert len(rows) == 3  # two evaluations
    values = [row.split(",") for row in rows[1:]]
    assert all(v[7] == "False" and np.isfinite(float(v[4])) for v in values)
    entry = learning.file_entry("naf_full", "Pendulum-v1")
    assert entry["file"].endswith("naf_full.yml") and entry["n_envs"] == 2
