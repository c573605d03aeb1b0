"""
sb3_naf's rl-zoo3 integration changes nothing in rl-zoo3 (its ``ExperimentManager``, ``ALGOS``,
``HYPERPARAMS_SAMPLER`` / ``HYPERPARAMS_CONVERTER``, the globals of its scripts), and Optuna trials run in threads
(``--n-jobs 2``) each train with exactly the hyperparameters they sampled.
"""

import contextlib
import subprocess
import sys
import textwrap
import threading
from pathlib import Path
from typing import Any

import pytest

from sb3_naf import NAF
from sb3_naf.train import main as train

ROOT = Path(__file__).resolve().parents[1]

#: run in a fresh interpreter: rl-zoo3's state before sb3_naf is imported, after, after build_experiment and after
#: each entry point; prints the names that changed and exits 1, or prints OK
ISOLATION_SCRIPT = r"""
import sys
import rl_zoo3.enjoy, rl_zoo3.train
from rl_zoo3 import exp_manager, hyperparams_opt, utils


def snapshot():
    # identities, not equality: a wrapped method or a replaced table must show
    tables = {
        "ALGOS": utils.ALGOS,
        "HYPERPARAMS_SAMPLER": hyperparams_opt.HYPERPARAMS_SAMPLER,
        "HYPERPARAMS_CONVERTER": hyperparams_opt.HYPERPARAMS_CONVERTER,
    }
    state = {f"{name} (object)": id(table) for name, table in tables.items()}
    state.update({f"{name}[{key!r}]": id(value) for name, table in tables.items() for key, value in table.items()})
    state.update(
        {f"ExperimentManager.{key}": id(value) for key, value in vars(exp_manager.ExperimentManager).items()}
    )
    for module in (exp_manager, rl_zoo3.train, rl_zoo3.enjoy):
        for name in ("ExperimentManager", "ALGOS", "HYPERPARAMS_SAMPLER", "HYPERPARAMS_CONVERTER"):
            if name in vars(module):
                state[f"{module.__name__}.{name}"] = id(vars(module)[name])
    return state


def check(when, before):
    after = snapshot()
    changed = sorted(key for key in before.keys() | after.keys() if before.get(key) != after.get(key))
    if changed:
        print(f"changed {when}: {changed}")
        sys.exit(1)


keep = [utils.ALGOS, hyperparams_opt.HYPERPARAMS_SAMPLER, dict(vars(exp_manager.ExperimentManager))]  # ids stay valid
before = snapshot()
import sb3_naf
check("by import sb3_naf", before)
import sb3_naf.zoo
check("by import sb3_naf.zoo", before)
td3 = sb3_naf.zoo.default_config_path().replace("naf.yml", "td3.yml")
sb3_naf.zoo.build_experiment("naf", "Pendulum-v1")
sb3_naf.zoo.build_experiment("td3", "Pendulum-v1", config=td3)
check("by build_experiment", before)
assert "naf" not in utils.ALGOS

from sb3_naf.enjoy import main as enjoy
from sb3_naf.record_video import main as record_video
from sb3_naf.train import main as train

log_folder = sys.argv[1]
train(["--algo", "naf", "--env", "Pendulum-v1", "-n", "20", "-f", log_folder, "--seed", "0", "--num-threads", "1",
       "--eval-freq", "-1", "--verbose", "0"])
check("by sb3_naf.train", before)
for main in (enjoy, record_video):
    try:
        main(["--help"])
    except SystemExit:
        pass
    check(f"by {main.__module__}", before)
print("OK")
"""


def test_importing_and_building_change_nothing_in_rl_zoo3(tmp_path: Path) -> None:
    """In a fresh interpreter: the same rl-zoo3 objects before and after sb3_naf is imported and used."""
    result = subprocess.run(
        [sys.executable, "-c", ISOLATION_SCRIPT, str(tmp_path / "logs")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    assert result.stdout.strip().endswith("OK")
    assert (tmp_path / "logs" / "naf" / "Pendulum-v1_1" / "Pendulum-v1.zip").is_file()  # the train run trained


#: a tiny NAF on Reacher3 (20-step episodes) with Algorithm 2's schedule and imagination rollouts
TINY_IMAGINATION = """\
    sb3_naf/Reacher3-v0:
      n_timesteps: 60
      policy: 'MlpPolicy'
      learning_starts: 40
      batch_size: 32
      buffer_size: 1000
      env_kwargs:
        max_episode_steps: 20
      policy_kwargs: "dict(net_arch=[32, 32])"
      imagination_schedule: [1, 2]
      callback:
        - sb3_naf.callbacks.ImaginationRolloutCallback:
            dynamics: "true"
            rollout_length: 2
            rollout_freq: 10
"""


def test_threaded_trials_train_with_their_own_hyperparameters(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """
    ``--n-jobs 2``: rl-zoo3 runs trials in two threads on one experiment manager. Each trial's model has exactly what
    its own trial sampled: I (``gradient_steps``), the rollout length (the callback's and the schedule's l), the
    rollout count, learning rate, batch size and tau, with a schedule object of its own. The two trials of a pair
    meet at a barrier in the middle of their sampling (when they suggest the learning rate), so that they overlap
    there, where per-trial state kept on the manager or in module globals mixes up.
    """
    import optuna

    config = tmp_path / "naf.yml"
    config.write_text(textwrap.dedent(TINY_IMAGINATION))
    seen: list[dict[str, Any]] = []
    barrier = threading.Barrier(2)
    suggest_float = optuna.trial.Trial.suggest_float
    learn = NAF.learn

    def meeting_suggest_float(self: optuna.trial.Trial, name: str, *args: Any, **kwargs: Any) -> float:
        value = suggest_float(self, name, *args, **kwargs)
        if name == "learning_rate":  # the first parameter of sample_naf_params
            # without a partner (a trial that failed early) the barrier breaks: the checks below still apply
            with contextlib.suppress(threading.BrokenBarrierError):
                barrier.wait(timeout=60)
        return value

    def recording_learn(self: NAF, *args: Any, callback: Any = None, **kwargs: Any) -> Any:
        from rl_zoo3.callbacks import TrialEvalCallback

        found = {type(c).__name__: c for c in callback}
        imagination = found["ImaginationRolloutCallback"]
        seen.append(
            {
                "trial": found[TrialEvalCallback.__name__].trial.number,
                "gradient_steps": self.gradient_steps,
                "schedule": self.replay_buffer_kwargs["schedule"],
                "rollout_length": imagination.rollout_length,
                "n_rollouts": imagination.n_rollouts,
                "learning_rate": self.learning_rate,
                "batch_size": self.batch_size,
                "tau": self.tau,
            }
        )
        return learn(self, *args, callback=callback, **kwargs)

    monkeypatch.setattr(optuna.trial.Trial, "suggest_float", meeting_suggest_float)
    monkeypatch.setattr(NAF, "learn", recording_learn)
    storage = tmp_path / "threads.log"
    train(["--algo", "naf", "--env", "sb3_naf/Reacher3-v0", "-conf", str(config), "-optimize", "--n-trials", "4",
           "--n-jobs", "2", "--sampler", "random", "--pruner", "none", "--eval-episodes", "1", "--storage",
           str(storage), "--study-name", "threads", "--seed", "0", "--num-threads", "1", "--no-optim-plots",
           "-f", str(tmp_path / "logs")])  # fmt: skip

    study = optuna.load_study(
        study_name="threads",
        storage=optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(str(storage))),
    )
    assert sorted(got["trial"] for got in seen) == [0, 1, 2, 3]
    for got in seen:
        p = study.trials[got["trial"]].params
        length = p["ImaginationRolloutCallback.rollout_length"]
        assert got["gradient_steps"] == p["gradient_steps"], got  # the schedule's I
        assert got["rollout_length"] == length and got["schedule"].imagined_per_real == length, got  # l, both places
        assert got["n_rollouts"] == p["ImaginationRolloutCallback.n_rollouts"], got
        assert got["learning_rate"] == p["learning_rate"] and got["tau"] == p["tau"], got
        assert got["batch_size"] == 2 ** p["batch_size_pow"], got
    assert len({id(got["schedule"]) for got in seen}) == 4  # a schedule is state: one per model
