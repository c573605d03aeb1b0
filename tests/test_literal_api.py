"""
The literal API, ``NAF("Reacher-v5").learn()``: a lone env (id, ``gym.Env`` or ``VecEnv``) means ``MlpPolicy`` on it
(``MultiInputPolicy`` for Dict observations), ``learn()`` without ``total_timesteps`` trains for the env's
``n_timesteps`` of ``zoo_configs/naf.yml`` (packaged as ``sb3_naf.common.zoo_defaults``) or a stated fallback, with a
progress bar when tqdm and rich are installed. SB3's ``NAF("MlpPolicy", env)`` and ``NAF.load`` are unchanged, and
the ambiguous cases fail with an error that says what was expected.
"""

import pathlib
import sys

import gymnasium as gym
import numpy as np
import pytest
from envs import SpaceEnv
from gymnasium import spaces
from stable_baselines3.common.env_util import make_vec_env

from sb3_naf import NAF, MlpPolicy, MultiInputPolicy

ZOO_CONFIG = pathlib.Path(__file__).resolve().parents[1] / "zoo_configs" / "naf.yml"
#: Tiny NAF settings: these tests check the API, not learning.
TINY = {
    "learning_starts": 20,
    "batch_size": 16,
    "buffer_size": 1_000,
    "gradient_steps": 1,
    "policy_kwargs": {"net_arch": [16]},
}
DICT_OBS = spaces.Dict({"position": spaces.Box(-1, 1, (2,), np.float32), "velocity": spaces.Box(-1, 1, (2,), np.float32)})


def env_id_of(model: NAF) -> str:
    assert model.env is not None
    return model.env.get_attr("spec")[0].id


@pytest.fixture
def progress_bar_calls(monkeypatch):
    """The ``progress_bar`` value of every ``learn()``: a spy on SB3's ``_init_callback``, which still runs."""
    calls: list[bool] = []
    original = NAF._init_callback

    def spy(self, callback, progress_bar=False):
        calls.append(progress_bar)
        return original(self, callback, progress_bar)

    monkeypatch.setattr(NAF, "_init_callback", spy)
    return calls


# --- a lone env means MlpPolicy on it -----------------------------------------------------------------------------


@pytest.mark.parametrize("env_id", ["Pendulum-v1", "sb3_naf/CartpoleSwingup-v0"])
def test_env_id_alone_means_mlp_policy(env_id):
    model = NAF(env_id, **TINY)
    assert model.policy_class is MlpPolicy
    assert env_id_of(model) == env_id


def test_env_object_alone_means_mlp_policy():
    model = NAF(gym.make("Pendulum-v1"), **TINY)
    assert model.policy_class is MlpPolicy
    vec_model = NAF(make_vec_env("Pendulum-v1", n_envs=2), **TINY)
    assert vec_model.policy_class is MlpPolicy
    assert vec_model.n_envs == 2


def test_dict_observation_env_alone_means_multi_input_policy():
    model = NAF(SpaceEnv(DICT_OBS), **TINY)
    assert model.policy_class is MultiInputPolicy


def test_literal_form_trains():
    """A real run of the literal form with a small explicit budget, keyword arguments as in SB3's form."""
    model = NAF("Pendulum-v1", seed=0, **TINY).learn(120)
    assert model.num_timesteps == 120
    assert model._n_updates == 100
    actions, _ = model.predict(np.zeros((4, 3), dtype=np.float32), deterministic=True)
    assert actions.shape == (4, 1)
    assert np.all(np.abs(actions) <= 2.0)


# --- SB3's forms and load are unchanged ---------------------------------------------------------------------------


def test_sb3_forms_unchanged(pendulum_env):
    by_name = NAF("MlpPolicy", "Pendulum-v1", **TINY)
    by_class = NAF(MlpPolicy, pendulum_env, **TINY)
    by_keywords = NAF(policy="MlpPolicy", env=pendulum_env, **TINY)
    for model in (by_name, by_class, by_keywords):
        assert model.policy_class is MlpPolicy
    assert env_id_of(by_name) == "Pendulum-v1"
    assert by_class.env is not None and by_class.env.envs[0].unwrapped is pendulum_env.unwrapped


@pytest.mark.parametrize("form", ["literal", "sb3"])
def test_load_still_works(tmp_path, form):
    model = NAF("Pendulum-v1", seed=0, **TINY) if form == "literal" else NAF("MlpPolicy", "Pendulum-v1", seed=0, **TINY)
    model.learn(60)
    model.save(tmp_path / "naf")
    obs = np.linspace(-1, 1, 12, dtype=np.float32).reshape(4, 3)
    expected, _ = model.predict(obs, deterministic=True)
    for loaded in (NAF.load(tmp_path / "naf"), NAF.load(tmp_path / "naf", env=gym.make("Pendulum-v1"))):
        assert loaded.policy_class is MlpPolicy
        np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], expected)
    NAF.load(tmp_path / "naf", env=gym.make("Pendulum-v1")).learn(30)


# --- learn() without total_timesteps -------------------------------------------------------------------------------


def test_packaged_budgets_match_zoo_configs():
    """The installed package cannot read zoo_configs/ (not in the wheel): its copy must equal the file."""
    yaml = pytest.importorskip("yaml")
    from sb3_naf.common import zoo_defaults

    config = yaml.safe_load(ZOO_CONFIG.read_text())
    from_file = {env_id: int(float(entry["n_timesteps"])) for env_id, entry in config.items() if "n_timesteps" in entry}
    assert from_file, f"no n_timesteps in {ZOO_CONFIG}"
    assert (
        from_file == zoo_defaults.NAF_N_TIMESTEPS
    ), f"sb3_naf/common/zoo_defaults.py is out of date with {ZOO_CONFIG.name}: set NAF_N_TIMESTEPS = {from_file!r}"


def test_default_budget_resolution():
    from sb3_naf.common import zoo_defaults

    assert NAF("Pendulum-v1", **TINY).default_total_timesteps() == zoo_defaults.NAF_N_TIMESTEPS["Pendulum-v1"]
    assert NAF("MlpPolicy", "Reacher-v5", **TINY).default_total_timesteps() == zoo_defaults.NAF_N_TIMESTEPS["Reacher-v5"]
    # No zoo entry (an env id the file does not have, an env without a spec): the fallback
    assert "MountainCarContinuous-v0" not in zoo_defaults.NAF_N_TIMESTEPS
    fallback = zoo_defaults.FALLBACK_TOTAL_TIMESTEPS
    assert NAF("MountainCarContinuous-v0", **TINY).default_total_timesteps() == fallback
    assert NAF(SpaceEnv(), **TINY).default_total_timesteps() == fallback
    # Looked up by the env's own id, also through VecEnv wrappers and with make() keyword arguments
    vec_env = make_vec_env("Pendulum-v1", n_envs=2, env_kwargs={"max_episode_steps": 50})
    assert NAF(vec_env, **TINY).default_total_timesteps() == zoo_defaults.NAF_N_TIMESTEPS["Pendulum-v1"]


def test_learn_without_budget_uses_the_default(monkeypatch):
    """``learn()`` trains for the resolved default (the table shrunk here, so that the run is short)."""
    from sb3_naf.common import zoo_defaults

    monkeypatch.setitem(zoo_defaults.NAF_N_TIMESTEPS, "Pendulum-v1", 70)
    monkeypatch.setattr(zoo_defaults, "FALLBACK_TOTAL_TIMESTEPS", 40)
    assert NAF("Pendulum-v1", **TINY).learn().num_timesteps == 70
    assert NAF("MlpPolicy", SpaceEnv(), **TINY).learn(progress_bar=False).num_timesteps == 40


def test_learn_without_budget_says_what_it_runs(monkeypatch, capsys):
    from sb3_naf.common import zoo_defaults

    monkeypatch.setitem(zoo_defaults.NAF_N_TIMESTEPS, "Pendulum-v1", 50)
    NAF("Pendulum-v1", **TINY).learn(progress_bar=False)
    out = capsys.readouterr().out
    assert "NAF: 50 env steps on Pendulum-v1 (zoo_configs/naf.yml's n_timesteps" in out
    assert f"{TINY.get('gradient_steps', 5)} gradient steps per env step" in out
    NAF("MlpPolicy", "Pendulum-v1", **TINY).learn(progress_bar=False)  # SB3's form, verbose=0: silent
    NAF("Pendulum-v1", **TINY).learn(30, progress_bar=False)  # a budget given: nothing to say
    assert "NAF:" not in capsys.readouterr().out


# --- progress bar ---------------------------------------------------------------------------------------------------


def test_literal_form_shows_a_progress_bar(progress_bar_calls):
    pytest.importorskip("tqdm")
    pytest.importorskip("rich")
    NAF("Pendulum-v1", **TINY).learn(30)
    NAF(gym.make("Pendulum-v1"), **TINY).learn(30)
    NAF("Pendulum-v1", **TINY).learn(30, progress_bar=False)
    NAF("MlpPolicy", "Pendulum-v1", **TINY).learn(30)
    NAF("MlpPolicy", "Pendulum-v1", **TINY).learn(30, progress_bar=True)
    assert progress_bar_calls == [True, True, False, False, True]


def test_no_progress_bar_without_tqdm_and_rich(monkeypatch, progress_bar_calls):
    for module in ("rich", "tqdm", "tqdm.rich"):  # a None entry makes `import module` raise ImportError
        monkeypatch.setitem(sys.modules, module, None)
    NAF("Pendulum-v1", **TINY).learn(30)
    assert progress_bar_calls == [False]


# --- ambiguous cases ------------------------------------------------------------------------------------------------


def test_misspelled_policy_names_the_aliases(pendulum_env):
    with pytest.raises(ValueError, match="Policy MlpPolcy unknown") as info:
        NAF("MlpPolcy", pendulum_env)
    message = str(info.value)
    assert "'MlpPolicy', 'CnnPolicy', 'MultiInputPolicy'" in message
    assert "did you mean 'MlpPolicy'" in message
    assert "NAF(env)" in message  # the env-id form is suggested


def test_unknown_env_id_alone():
    with pytest.raises(ValueError, match="neither a NAF policy") as info:
        NAF("Reachr-v5")
    message = str(info.value)
    assert "did you mean 'Reacher-v5'" in message
    assert "gym.register_envs" in message  # how to register another package's envs


def test_policy_alias_without_env():
    with pytest.raises(ValueError, match=r"NAF\('MlpPolicy'\) needs an env"):
        NAF("MlpPolicy")
    with pytest.raises(ValueError, match="needs an env"):
        NAF(MlpPolicy)


@pytest.mark.parametrize(
    "make_args",
    [
        lambda: ("Pendulum-v1", "Reacher-v5"),
        lambda: ("Pendulum-v1", gym.make("Pendulum-v1")),
        lambda: (gym.make("Pendulum-v1"), gym.make("Pendulum-v1")),
        lambda: (make_vec_env("Pendulum-v1"), "Pendulum-v1"),
    ],
    ids=["id-id", "id-env", "env-env", "vecenv-id"],
)
def test_two_envs(make_args):
    with pytest.raises(ValueError, match=r"two envs.*NAF\(env\).*NAF\('MlpPolicy', env\)"):
        NAF(*make_args())


@pytest.mark.parametrize("first", ["Pendulum-v1", "env"])
def test_swapped_arguments(first):
    env = "Pendulum-v1" if first == "Pendulum-v1" else gym.make("Pendulum-v1")
    with pytest.raises(ValueError, match=r"wrong order.*NAF\('MlpPolicy', env\)"):
        NAF(env, "MlpPolicy")


def test_demo_trains_for_the_default_budget(tmp_path, monkeypatch):
    """``make demo`` without ``--timesteps`` uses the same default as ``learn()`` (the table shrunk here)."""
    import json

    from sb3_naf import demo
    from sb3_naf.common import zoo_defaults

    monkeypatch.setitem(zoo_defaults.NAF_N_TIMESTEPS, "Pendulum-v1", 60)
    argv = ["--env", "Pendulum-v1", "--eval-episodes", "1", "--out", str(tmp_path), "--no-progress-bar"]
    demo.main(argv)
    result = json.loads((tmp_path / "naf_Pendulum-v1_seed0" / "result.json").read_text())
    assert result["timesteps"] == 60
