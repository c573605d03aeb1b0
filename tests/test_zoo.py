"""
The rl-zoo3 workflow: ``python -m sb3_naf.train / enjoy / record_video`` with ``--algo naf``, the packaged
``zoo_configs/naf.yml``, sb3_naf's YAML keys (``noise_type: precision-ou``, ``imagination_schedule``), the
model-based callbacks through rl-zoo3's ``callback:`` key, and the errors for a bad hyperparameter file.

Runs are tiny (a few hundred env steps, in-process but for one ``python -m`` run).
"""

import argparse
import pickle
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import gymnasium as gym
import pytest
import yaml
from rl_zoo3.utils import ALGOS
from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

from sb3_naf import NAF, PrecisionOUNoise, zoo
from sb3_naf.common.buffers import ImaginationReplayBuffer
from sb3_naf.enjoy import main as enjoy
from sb3_naf.record_video import main as record_video
from sb3_naf.train import main as train

ROOT = Path(__file__).resolve().parents[1]
PACKAGED = yaml.safe_load(Path(zoo.default_config_path()).read_text())

#: what every tiny run passes: one thread (the machine is shared), no evaluation env
QUIET = ["--seed", "0", "--num-threads", "1", "--eval-freq", "-1"]


def write_config(tmp_path: Path, text: str, name: str = "config.yml") -> str:
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return str(path)


def run_dir(log_folder: Path, env_id: str, run_id: int = 1) -> Path:
    """rl-zoo3's folder of a run: ``/`` in env ids becomes ``-``."""
    name = env_id.replace("/", "-")
    return log_folder / "naf" / f"{name}_{run_id}"


def saved_files(log_folder: Path, env_id: str) -> dict[str, Path]:
    folder = run_dir(log_folder, env_id)
    name = env_id.replace("/", "-")
    return {
        "model": folder / f"{name}.zip",
        "config": folder / name / "config.yml",
        "args": folder / name / "args.yml",
        "monitor": folder / "0.monitor.csv",
        "buffer": folder / "replay_buffer.pkl",
    }


def monitor_lengths(path: Path) -> list[int]:
    """Episode lengths of an SB3 monitor file."""
    rows = path.read_text().splitlines()[2:]  # JSON header, column names
    return [int(row.split(",")[1]) for row in rows]


# --- entry points -------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("main", [train, enjoy, record_video], ids=["train", "enjoy", "record_video"])
def test_help_lists_naf(main: Any, capsys: pytest.CaptureFixture[str]) -> None:
    before = list(sys.argv)
    with pytest.raises(SystemExit) as exit_info:
        main(["--help"])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    assert "ppo_lstm,naf}" in out
    assert out.startswith(f"usage: python -m {main.__module__}")
    assert sys.argv == before  # restored
    assert "naf" not in ALGOS  # rl-zoo3's own table (tests/test_zoo_isolation.py checks the rest)


@pytest.mark.parametrize(
    "argv, added",
    [
        (["--algo", "naf", "--env", "Pendulum-v1"], True),
        (["--algo=naf"], True),
        (["--algo", "naf", "-conf", "mine.yml"], False),
        (["--algo", "naf", "--conf", "mine.yml"], False),  # argparse's abbreviation of --conf-file
        (["--algo", "naf", "--conf-file=mine.yml"], False),
        (["--algo", "td3"], False),
        ([], False),
    ],
)
def test_default_config_only_for_naf_without_conf(argv: list[str], added: bool) -> None:
    result = zoo.with_default_config(argv)
    assert result == ([*argv, "--conf-file", zoo.default_config_path()] if added else argv)


def test_default_config_is_the_packaged_file() -> None:
    path = Path(zoo.default_config_path())
    assert path.is_file() and path.parent.name == "zoo_configs" and path.parent.parent.name == "sb3_naf"
    assert path.read_text() == (ROOT / "zoo_configs" / "naf.yml").read_text()


# --- end to end ---------------------------------------------------------------------------------------------------


def test_python_m_train_pendulum_then_enjoy(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The documented command line, in a real process; then enjoy loads and runs the model."""
    command = [sys.executable, "-m", "sb3_naf.train", "--algo", "naf", "--env", "Pendulum-v1", "-n", "300"]
    command += ["-f", str(tmp_path), *QUIET]
    result = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    files = saved_files(tmp_path, "Pendulum-v1")
    for key in ("model", "config", "args", "monitor"):
        assert files[key].is_file(), key
    config = yaml.load(files["config"].read_text(), Loader=yaml.UnsafeLoader)
    assert config == PACKAGED["Pendulum-v1"]
    args = yaml.load(files["args"].read_text(), Loader=yaml.UnsafeLoader)
    assert args["algo"] == "naf" and args["conf_file"] == zoo.default_config_path()
    assert monitor_lengths(files["monitor"]) == [200]  # one finished Pendulum episode in 300 steps
    model = NAF.load(files["model"])
    assert model.num_timesteps == 300
    assert model.policy_kwargs == eval(PACKAGED["Pendulum-v1"]["policy_kwargs"])  # the towers of the packaged file

    capsys.readouterr()
    enjoy(["--algo", "naf", "--env", "Pendulum-v1", "-f", str(tmp_path), "-n", "50", "--no-render", "--num-threads", "1"])
    assert f"Loading {files['model']}" in capsys.readouterr().out


@pytest.fixture(scope="module")
def cartpole_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An sb3_naf/ domain trained for one episode (200 steps) with the packaged config."""
    log_folder = tmp_path_factory.mktemp("zoo_cartpole")
    train(["--algo", "naf", "--env", "sb3_naf/CartpoleSwingup-v0", "-n", "200", "-f", str(log_folder), *QUIET])
    return log_folder


def test_sb3_naf_domain_train_and_enjoy(cartpole_run: Path, capsys: pytest.CaptureFixture[str]) -> None:
    env_id = "sb3_naf/CartpoleSwingup-v0"
    files = saved_files(cartpole_run, env_id)
    assert run_dir(cartpole_run, env_id).name == "sb3_naf-CartpoleSwingup-v0_1"
    for key in ("model", "config", "args", "monitor"):
        assert files[key].is_file(), key
    assert yaml.load(files["config"].read_text(), Loader=yaml.UnsafeLoader) == PACKAGED[env_id]
    assert monitor_lengths(files["monitor"]) == [200]

    capsys.readouterr()
    enjoy(["--algo", "naf", "--env", env_id, "-f", str(cartpole_run), "-n", "201", "--no-render", "--num-threads", "1"])
    out = capsys.readouterr().out
    assert f"Loading {files['model']}" in out
    assert "Episode Length 200" in out  # the loaded agent ran a whole episode


def test_continue_training_a_trained_agent(cartpole_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``-i <model.zip>``: NAFExperimentManager loads the trained NAF (rl-zoo3's own manager knows no ``naf``)."""
    env_id = "sb3_naf/CartpoleSwingup-v0"
    trained = saved_files(cartpole_run, env_id)["model"]
    capsys.readouterr()
    train(["--algo", "naf", "--env", env_id, "-i", str(trained), "-n", "20", "-f", str(tmp_path), *QUIET])
    assert "Loading pretrained agent" in capsys.readouterr().out
    model = NAF.load(saved_files(tmp_path, env_id)["model"])
    assert model.num_timesteps == 20
    assert model.policy_kwargs == NAF.load(trained).policy_kwargs  # the loaded policy, not the file's


def test_record_video(cartpole_run: Path) -> None:
    env_id = "sb3_naf/CartpoleSwingup-v0"
    try:
        env = gym.make(env_id, render_mode="rgb_array")
        env.reset(seed=0)
        env.render()
        env.close()
    except Exception as error:  # pragma: no cover - depends on the machine's OpenGL
        pytest.skip(f"no OpenGL backend for offscreen rendering: {error!r}")
    output = cartpole_run / "videos"
    record_video(["--algo", "naf", "--env", env_id, "-f", str(cartpole_run), "-n", "10", "-o", str(output)])
    videos = list(output.glob("*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 0


# --- sb3_naf's YAML keys and callbacks ------------------------------------------------------------------------------

#: a tiny NAF on Reacher3 with 20-step episodes (rl-zoo3 passes env_kwargs to gym.make, which takes max_episode_steps)
TINY_REACHER = """\
    sb3_naf/Reacher3-v0:
      n_timesteps: 100
      policy: 'MlpPolicy'
      learning_starts: 40
      batch_size: 32
      buffer_size: 1000
      env_kwargs:
        max_episode_steps: 20
      policy_kwargs: "dict(net_arch=[32, 32])"
"""


def test_precision_noise_and_mpc_episodes(tmp_path: Path) -> None:
    config = write_config(
        tmp_path,
        TINY_REACHER + """\
      gradient_steps: 1
      noise_type: 'precision-ou'
      noise_std: 0.3
      noise_theta: 0.2
      noise_dt: 0.02
      noise_precision_start: 30
      callback:
        - sb3_naf.callbacks.MPCEpisodeCallback:
            mpc_fraction: 0.5
""",
    )
    env_id = "sb3_naf/Reacher3-v0"
    train(["--algo", "naf", "--env", env_id, "-conf", config, "-f", str(tmp_path), "--save-replay-buffer", *QUIET])
    files = saved_files(tmp_path, env_id)
    model = NAF.load(files["model"])
    noise = model.action_noise
    assert isinstance(noise, PrecisionOUNoise)
    assert (noise.sigma, noise.theta, noise.dt, noise.precision_start) == (0.3, 0.2, 0.02, 30)
    assert noise.scale is not None  # NAF handed it precisions after noise_precision_start draws (NAF-P)
    # The agent's own 100 steps are 5 monitored episodes; the buffer holds them plus whole 20-step MPC episodes,
    # which only the callback writes (they are not env steps of the algorithm)
    assert monitor_lengths(files["monitor"]) == [20] * 5
    with open(files["buffer"], "rb") as file:
        buffer = pickle.load(file)
    n_mpc = buffer.size() - model.num_timesteps
    assert model.num_timesteps == 100
    assert n_mpc >= 20 and n_mpc % 20 == 0, buffer.size()


def test_imagination_schedule_and_rollouts(tmp_path: Path) -> None:
    config = write_config(
        tmp_path,
        TINY_REACHER + """\
      imagination_schedule: [1, 2]
      noise_type: 'normal'
      noise_std: 0.3
      callback:
        - sb3_naf.callbacks.ImaginationRolloutCallback:
            dynamics: "true"
            rollout_length: 2
            n_rollouts: 4
            rollout_freq: 10
""",
    )
    env_id = "sb3_naf/Reacher3-v0"
    train(["--algo", "naf", "--env", env_id, "-conf", config, "-f", str(tmp_path), "--save-replay-buffer", *QUIET])
    files = saved_files(tmp_path, env_id)
    model = NAF.load(files["model"])
    assert model.gradient_steps == 1  # I: the schedule adds the I * l imagined updates while the callback runs
    assert model.replay_buffer_class is ImaginationReplayBuffer
    schedule = model.replay_buffer_kwargs["schedule"]  # saved with the model, the counts of the run
    assert schedule.imagined_per_real == 2
    assert 0 < schedule.n_imagined_minibatches <= 2 * schedule.n_real_minibatches  # l = 2 imagined per real one
    assert yaml.load(files["config"].read_text(), Loader=yaml.UnsafeLoader)["imagination_schedule"] == [1, 2]
    with open(files["buffer"], "rb") as file:
        buffer = pickle.load(file)
    assert isinstance(buffer, ImaginationReplayBuffer)
    assert buffer.size() == 100 and buffer.imagined_size() > 0  # the callback's rollouts


def test_dotted_replay_buffer_class_and_imagination_mapping() -> None:
    hyperparams = zoo.expand_hyperparameters(
        {
            "replay_buffer_class": "sb3_naf.common.buffers.ImaginationReplayBuffer",
            "replay_buffer_kwargs": {"real_ratio": 0.5},
        }
    )
    assert hyperparams["replay_buffer_class"] is ImaginationReplayBuffer
    schedule = zoo.expand_hyperparameters(
        {"imagination_schedule": {"updates_per_step": 2, "rollout_length": 3, "imagined_buffer_size": 500, "tau": 0.004}}
    )
    assert schedule["gradient_steps"] == 2 and schedule["tau"] == 0.004  # I; tau spread over each step's 1 + l updates
    assert schedule["replay_buffer_kwargs"]["imagined_buffer_size"] == 500
    assert schedule["replay_buffer_kwargs"]["schedule"].imagined_per_real == 3
    assert schedule["replay_buffer_kwargs"]["schedule"].spread_tau
    assert "imagination_schedule" not in schedule
    assert zoo.expand_hyperparameters({"imagination_schedule": None, "gradient_steps": 1}) == {"gradient_steps": 1}


def test_imagination_schedule_of_params_replaces_the_files_gradient_steps(tmp_path: Path) -> None:
    """-params "imagination_schedule:[2, 3]" on the packaged file (gradient_steps: 1): the schedule wins."""
    args = argparse.Namespace()
    manager = zoo.NAFExperimentManager(
        args,
        "naf",
        "Pendulum-v1",
        str(tmp_path),
        eval_freq=-1,
        hyperparams={"imagination_schedule": [2, 3]},
        config=zoo.default_config_path(),
        verbose=0,
    )
    hyperparams, saved = manager.read_hyperparameters()
    assert "gradient_steps" not in saved and saved["imagination_schedule"] == [2, 3]
    processed, *_ = manager._preprocess_hyperparams(hyperparams)
    assert processed["gradient_steps"] == 2 and processed["replay_buffer_class"] is ImaginationReplayBuffer
    assert processed["replay_buffer_kwargs"]["schedule"].imagined_per_real == 3


# --- the packaged file ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("env_id", sorted(PACKAGED))
def test_packaged_config_builds_model(env_id: str, tmp_path: Path) -> None:
    """Every entry of zoo_configs/naf.yml goes through rl-zoo3's hyperparameter path to a NAF model."""
    entry = PACKAGED[env_id]
    manager = zoo.NAFExperimentManager(
        argparse.Namespace(), "naf", env_id, str(tmp_path), eval_freq=-1, config=zoo.default_config_path(), verbose=0
    )
    result = manager.setup_experiment()
    assert result is not None
    model, saved = result
    try:
        assert isinstance(model, NAF)
        assert dict(saved) == entry
        assert manager.n_timesteps == entry["n_timesteps"]
        assert model.gradient_steps == entry.get("gradient_steps", 5)
        assert model.policy_kwargs == eval(entry["policy_kwargs"])
        noise_class = {
            "normal": NormalActionNoise,
            "ornstein-uhlenbeck": OrnsteinUhlenbeckActionNoise,
            "precision-ou": PrecisionOUNoise,
        }[entry["noise_type"]]
        assert isinstance(model.action_noise, noise_class)
    finally:
        assert model.env is not None
        model.env.close()


# --- errors ---------------------------------------------------------------------------------------------------------

GOOD = """\
    Pendulum-v1:
      n_timesteps: 100
      policy: 'MlpPolicy'
"""


@pytest.mark.parametrize(
    "extra, env_id, error, message",
    [
        ("", "Reacher-v5", ValueError, r"no hyperparameters for env 'Reacher-v5'.*the file has 'Pendulum-v1'"),
        (
            "  learning_rat: 0.001\n",
            "Pendulum-v1",
            ValueError,
            r"unknown hyperparameter 'learning_rat' \(did you mean 'learning_rate'",
        ),
        (
            "  callback:\n    - sb3_naf.callbacks.MPCEpisodeCalback:\n        mpc_fraction: 0.5\n",
            "Pendulum-v1",
            ImportError,
            r"callback 'sb3_naf.callbacks.MPCEpisodeCalback' cannot be imported.*did you mean 'MPCEpisodeCallback'",
        ),
        (
            "  callback:\n    - sb3_naf.callbacks.MPCEpisodeCallback:\n        mpc_fractoin: 0.5\n",
            "Pendulum-v1",
            ValueError,
            r"callback 'sb3_naf.callbacks.MPCEpisodeCallback' has no argument 'mpc_fractoin'",
        ),
        (
            "  callback: MPCEpisodeCallback\n",
            "Pendulum-v1",
            ImportError,
            r"did you mean 'sb3_naf.callbacks.MPCEpisodeCallback'",
        ),
        (
            "  replay_buffer_class: sb3_naf.common.buffers.ImaginationBuffer\n",
            "Pendulum-v1",
            ImportError,
            r"'replay_buffer_class' 'sb3_naf.common.buffers.ImaginationBuffer' cannot be imported",
        ),
        (
            "  noise_type: normal\n  noise_std: 0.1\n  noise_theta: 0.2\n",
            "Pendulum-v1",
            ValueError,
            r"'noise_theta' applies to",
        ),
        ("  noise_type: gaussian\n  noise_std: 0.1\n", "Pendulum-v1", ValueError, r"unknown noise_type 'gaussian'"),
        ("  imagination_schedule: [1, 2]\n  gradient_steps: 4\n", "Pendulum-v1", ValueError, r"sets \['gradient_steps'\]"),
        ("  imagination_schedule: [1]\n", "Pendulum-v1", ValueError, r"imagination_schedule must be"),
        ("  seed: 3\n", "Pendulum-v1", ValueError, r"'seed' is set by rl-zoo3 from the command line \(--seed\)"),
    ],
    ids=[
        "missing-env",
        "unknown-key",
        "callback-import",
        "callback-argument",
        "callback-not-dotted",
        "buffer-import",
        "noise-key",
        "noise-type",
        "imagination-clash",
        "imagination-malformed",
        "reserved",
    ],
)
def test_bad_config_errors_name_key_and_file(
    tmp_path: Path, extra: str, env_id: str, error: type[Exception], message: str
) -> None:
    config = write_config(tmp_path, GOOD + textwrap.indent(extra, "    "), name="bad.yml")
    with pytest.raises(error, match=message) as info:
        train(["--algo", "naf", "--env", env_id, "-conf", config, "-f", str(tmp_path / "logs"), *QUIET])
    text = str(info.value)
    assert text.startswith(config)  # the file ...
    if env_id == "Pendulum-v1":
        assert f"env '{env_id}'" in text  # ... and the env entry
    assert not (tmp_path / "logs").exists()  # before anything was built


def test_bad_params_key_names_the_command_line(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"^-params / --hyperparams, env 'Pendulum-v1': unknown hyperparameter 'tua'"):
        train(["--algo", "naf", "--env", "Pendulum-v1", "-params", "tua:0.01", "-f", str(tmp_path), *QUIET])


def test_other_algorithms_are_checked_too(tmp_path: Path) -> None:
    config = write_config(tmp_path, GOOD + "      learning_rat: 0.001\n", name="td3.yml")
    with pytest.raises(ValueError, match=r"unknown hyperparameter 'learning_rat'.*argument of TD3"):
        train(["--algo", "td3", "--env", "Pendulum-v1", "-conf", config, "-f", str(tmp_path), *QUIET])


def test_rl_zoo3_configs_pass_the_key_check() -> None:
    """No false alarms: every entry of rl-zoo3's own files has known keys (class paths are not imported here)."""
    import rl_zoo3
    from rl_zoo3.utils import ALGOS

    folder = Path(rl_zoo3.__file__).parent / "hyperparams"
    checked = 0
    for algo in ALGOS:
        path = folder / f"{algo}.yml"
        if not path.is_file():
            continue
        for env_id, hyperparams in yaml.safe_load(path.read_text()).items():
            keys_only = {key: value for key, value in hyperparams.items() if key not in ("env_wrapper", "callback")}
            zoo.check_hyperparameters(keys_only, algo, env_id, str(path))
            checked += 1
    assert checked > 200


# --- Optuna: --optimize, --storage shared by several workers, --trial-id ---------------------------------------------


def optimize_command(tmp_path: Path, storage: Path, n_trials: int) -> list[str]:
    return [
        "--algo", "naf", "--env", "Pendulum-v1", "-n", "200", "-optimize", "--n-trials", str(n_trials), "--n-jobs", "1",
        "--sampler", "random", "--pruner", "none", "--eval-episodes", "1", "-f", str(tmp_path / "logs"),
        "--storage", str(storage), "--study-name", "naf-study", "--seed", "0", "--num-threads", "1",
    ]  # fmt: skip


def test_optimize_runs_two_trials_and_a_stored_trial_trains(tmp_path: Path) -> None:
    import optuna

    storage = tmp_path / "study.log"
    train(optimize_command(tmp_path, storage, 2))
    study = optuna.load_study(
        study_name="naf-study",
        storage=optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(str(storage))),
    )
    trials = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert len(trials) == 2
    assert {"learning_rate", "noise_type", "net_arch", "batch_norm", "gradient_steps", "mu_penalty_coef"} <= set(
        trials[0].params
    )
    # --trial-id: training from a stored trial uses its hyperparameters (converted back: batch_size, policy_kwargs)
    train(["--algo", "naf", "--env", "Pendulum-v1", "-n", "200", "-f", str(tmp_path / "train"), "--storage", str(storage),
           "--study-name", "naf-study", "--trial-id", "1", "--seed", "0"])  # fmt: skip
    model = NAF.load(saved_files(tmp_path / "train", "Pendulum-v1")["model"])
    params = study.trials[1].params
    assert model.lr_schedule(1.0) == pytest.approx(params["learning_rate"])
    assert model.batch_size == 2 ** params["batch_size_pow"] and model.gradient_steps == params["gradient_steps"]
    assert model.policy.naf_net.batch_norm == params["batch_norm"]


def test_optimize_samples_the_model_based_knobs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """
    A file with MPC episodes, imagination rollouts and Algorithm 2's schedule: each trial samples the callbacks' knobs
    and trains with them (the schedule's I and l included); --trial-id puts them back into the callbacks and schedule.
    """
    import optuna

    config = write_config(
        tmp_path,
        TINY_REACHER + """\
      imagination_schedule: [1, 2]
      callback:
        - sb3_naf.callbacks.MPCEpisodeCallback:
            mpc_fraction: 0.5
        - sb3_naf.callbacks.ImaginationRolloutCallback:
            dynamics: "true"
            rollout_length: 2
            rollout_freq: 10
""",
    )
    seen: list[dict[str, Any]] = []  # what each trained model got
    learn = NAF.learn

    def recording_learn(self: NAF, *args: Any, callback: Any = None, **kwargs: Any) -> Any:
        items = callback if isinstance(callback, list) else getattr(callback, "callbacks", [callback])
        found = {type(c).__name__: c for c in items}
        seen.append(
            {
                "gradient_steps": self.gradient_steps,
                "imagined_per_real": self.replay_buffer_kwargs["schedule"].imagined_per_real,
                "mpc_fraction": found["MPCEpisodeCallback"].mpc_fraction,
                "rollout_length": found["ImaginationRolloutCallback"].rollout_length,
                "n_rollouts": found["ImaginationRolloutCallback"].n_rollouts,
            }
        )
        return learn(self, *args, callback=callback, **kwargs)

    monkeypatch.setattr(NAF, "learn", recording_learn)
    storage = tmp_path / "mb.log"
    env_id = "sb3_naf/Reacher3-v0"
    common = ["--algo", "naf", "--env", env_id, "-conf", config, "--storage", str(storage), "--study-name", "mb",
              "--seed", "0", "--num-threads", "1"]  # fmt: skip
    train([*common, "-n", "100", "-optimize", "--n-trials", "2", "--n-jobs", "1", "--sampler", "random",
           "--pruner", "none", "--eval-episodes", "1", "-f", str(tmp_path / "logs")])  # fmt: skip
    study = optuna.load_study(
        study_name="mb", storage=optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(str(storage)))
    )
    trials = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert len(trials) == 2 and len(seen) == 2
    for trial, got in zip(trials, seen, strict=True):
        p = trial.params
        length = p["ImaginationRolloutCallback.rollout_length"]
        assert got["mpc_fraction"] == p["MPCEpisodeCallback.mpc_fraction"]
        assert (got["rollout_length"], got["n_rollouts"]) == (length, p["ImaginationRolloutCallback.n_rollouts"])
        assert got["gradient_steps"] == p["gradient_steps"] and got["imagined_per_real"] == length  # I and l
    # --trial-id 1: the knobs go back into the callbacks, I and l into the schedule (config.yml: what was trained)
    seen.clear()
    train([*common, "-n", "100", "--trial-id", "1", "--eval-freq", "-1", "-f", str(tmp_path / "train")])
    p = study.trials[1].params
    length = p["ImaginationRolloutCallback.rollout_length"]
    assert seen[0]["mpc_fraction"] == p["MPCEpisodeCallback.mpc_fraction"] and seen[0]["rollout_length"] == length
    assert seen[0]["gradient_steps"] == p["gradient_steps"] and seen[0]["imagined_per_real"] == length
    saved = yaml.load(saved_files(tmp_path / "train", env_id)["config"].read_text(), Loader=yaml.UnsafeLoader)
    saved = dict(saved)
    assert saved["imagination_schedule"] == {"updates_per_step": p["gradient_steps"], "rollout_length": length}
    assert "gradient_steps" not in saved and not any("." in key for key in saved)


def test_two_worker_processes_share_one_study(tmp_path: Path) -> None:
    """Two processes on one --storage (a journal file) complete one study: how tuning scales past one machine."""
    import optuna

    storage = tmp_path / "shared.log"
    command = [sys.executable, "-m", "sb3_naf.train", *optimize_command(tmp_path, storage, 1)]
    workers = [
        subprocess.Popen(command, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True) for _ in range(2)
    ]
    try:
        outputs = [worker.communicate(timeout=300)[0] for worker in workers]
    finally:
        for worker in workers:  # never leave a worker running past a failed test
            if worker.poll() is None:
                worker.kill()
    assert all(worker.returncode == 0 for worker in workers), outputs
    study = optuna.load_study(
        study_name="naf-study",
        storage=optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(str(storage))),
    )
    assert len([t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]) == 2


@pytest.mark.parametrize("algo", ["td3", "ddpg", "sac"])
def test_the_baselines_files_pass_the_checks(algo: str) -> None:
    """The comparison files beside naf.yml (benchmarks: NAF vs DDPG / TD3 / SAC) are valid rl-zoo3 entries."""
    path = Path(zoo.default_config_path()).with_name(f"{algo}.yml")
    entries = yaml.safe_load(path.read_text())
    assert {"Pendulum-v1", "Reacher-v5", "sb3_naf/CartpoleSwingup-v0", "sb3_naf/Reacher3-v0", "sb3_naf/Peg-v0"} <= set(entries)
    for env_id, entry in entries.items():
        zoo.check_hyperparameters(entry, algo, env_id, str(path))
