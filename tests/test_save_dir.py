"""
``NAF.save`` on paths SB3 itself corrects (``save_util.open_path``): a folder in the way of the archive is kept, and
the archive goes to ``<path>_2`` (``_2_2`` if that is a folder too) with SB3's warning; a missing parent folder is
created, with SB3's warning. NAF writes atomically, SB3 does not: the paths and warnings must be the same anyway.
Saving where a folder has the archive's name does not raise ``IsADirectoryError`` (as ``os.replace`` onto it would).
"""

import pathlib
import warnings

import numpy as np
import pytest
from envs import SpaceEnv
from stable_baselines3 import TD3

from sb3_naf import NAF


def _save_and_record(model, base: pathlib.Path, name: str) -> tuple[list[str], list[str]]:
    """Save under ``base`` / ``name``; return the warnings (``base`` replaced by ``<base>``) and the files under ``base``."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model.save(base / name)
    messages = [str(w.message).replace(str(base), "<base>") for w in caught if issubclass(w.category, UserWarning)]
    files = sorted(str(p.relative_to(base)) for p in base.rglob("*"))
    return messages, files


@pytest.mark.parametrize(
    "folders, name",
    [
        (["x.zip"], "x.zip"),  # the archive's own name is a folder
        (["x.zip", "x.zip_2"], "x.zip"),  # and the first fallback as well
        (["m.zip"], "m"),  # ".zip" appended, then a folder
        (["m"], "m"),  # a suffix-less folder: the archive goes beside it as m.zip
        ([], "new/parent/model"),  # missing parents
    ],
)
def test_save_corrects_paths_like_sb3(tmp_path: pathlib.Path, folders: list[str], name: str) -> None:
    env = SpaceEnv()
    naf = NAF("MlpPolicy", env, learning_starts=10, buffer_size=100, policy_kwargs={"net_arch": [8]}, seed=0)
    td3 = TD3("MlpPolicy", env, learning_starts=10, buffer_size=100, policy_kwargs={"net_arch": [8]}, seed=0)
    results = {}
    for algo, model in (("sb3", td3), ("naf", naf)):
        base = tmp_path / algo
        base.mkdir()
        for folder in folders:
            (base / folder).mkdir()
        results[algo] = _save_and_record(model, base, name)
    assert results["naf"] == results["sb3"]
    # the archive NAF wrote (the one file that is not a folder) loads, and no temporary file is left behind
    base = tmp_path / "naf"
    archives = [p for p in base.rglob("*") if p.is_file()]
    assert len(archives) == 1 and not archives[0].name.startswith(".")
    obs = np.stack([env.observation_space.sample() for _ in range(3)])
    np.testing.assert_array_equal(NAF.load(archives[0]).predict(obs)[0], naf.predict(obs)[0])
