"""
The save file of :class:`~sb3_naf.dynamics.TVLGModel`: an ``.npz`` of the fitted arrays with the constructor options
and fit state as one JSON string. The functions here are the model's methods (``TVLGModel.save = save``, ...):
``self`` is the model.
"""

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sb3_naf.dynamics.rewards import observation_reward_fn

if TYPE_CHECKING:
    from sb3_naf.dynamics.tvlg.model import ObservationRewardFn, ObservationTerminationFn, TVLGModel

#: Version of the file written by :meth:`TVLGModel.save <sb3_naf.dynamics.TVLGModel.save>` (2: with the Gaussians of
#: the inputs; a format-1 file loads without them, and its model's ``disagreement`` asks for a refit).
SAVE_FORMAT = 2


def _jsonable(value: Any) -> Any:
    """Tuples and numpy values as JSON types (env kwargs saved with a model)."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def _config(self) -> dict[str, Any]:
    """:return: the constructor options that rebuild the model (without its bounds and functions)"""
    return {
        "observation_dim": self.observation_dim,
        "action_dim": self.action_dim,
        "prior": self.prior,
        "prior_strength": self.prior_strength,
        "ridge": self.ridge,
        "reward_ridge": self.reward_ridge,
        "expansion_reward": self.expansion_reward,
        "env_id": self.env_id,
        "env_kwargs": self.env_kwargs,
        "imagination_noise": self.imagination_noise,
        "anchored_imagination": self.anchored_imagination,
        "gmm_components": self.gmm_components,
        "seed": self._seed,
    }


def save(self, path: str | Path) -> None:
    """
    Write the constructor options and every fitted array to an ``.npz`` file at ``path`` (exactly that name). A
    ``reward_fn`` or custom ``termination_fn`` is not written: pass them to :meth:`load` again.

    :param path: file path
    """
    state = {
        "format": SAVE_FORMAT,
        "config": self._config(),
        "user_seeded": self.user_seeded,
        "custom_reward": self.reward_fn is not None and self.reward_env is None,
        "reward_env": self.reward_env,
        "custom_termination": self.custom_termination,
        "n_fits": self.n_fits,
        "is_fitted": self.is_fitted,
        "horizon": self.horizon,
        "reward_quadratic": self.reward_quadratic,
        "reward_c": self.reward_c,
        "reward_fit_rmse": self.reward_fit_rmse,
    }
    arrays = {
        name: getattr(self, name)
        for name in (
            "action_low",
            "action_high",
            "F",
            "f",
            "covariance",
            "counts",
            "input_mean",
            "input_precision",
            "x0_mean",
            "x0_covariance",
            "global_F",
            "global_f",
            "global_covariance",
            "reward_g",
            "reward_H",
        )
    }
    with open(path, "wb") as file:
        np.savez(file, state=np.array(json.dumps(state)), **arrays)


def load(
    cls: type["TVLGModel"],
    path: str | Path,
    reward_fn: "ObservationRewardFn | None" = None,
    termination_fn: "ObservationTerminationFn | None" = None,
) -> "TVLGModel":
    """
    Rebuild a saved model: the same F, f, covariances and step outputs. Its random numbers restart from the saved
    seed (call :meth:`seed` to choose another).

    :param path: file written by :meth:`save`
    :param reward_fn: required when the saved model had one (it is not saved), e.g. ``TVLGModel.load(path,
        reward_fn=...)``
    :param termination_fn: required when the saved model had a custom one
    """
    with np.load(path, allow_pickle=False) as data:
        arrays = {name: data[name] for name in data.files}
    try:
        state = json.loads(str(arrays.pop("state")))
    except (KeyError, ValueError) as error:
        raise ValueError(f"{path} is not a TVLGModel file") from error
    if state.get("format") not in (1, SAVE_FORMAT):
        raise ValueError(f"{path} is not a TVLGModel file of format 1 to {SAVE_FORMAT}")
    if state["custom_reward"] and reward_fn is None:
        raise ValueError(f"The model saved in {path} had a reward_fn, which is not saved: pass it to load()")
    if state["custom_termination"] and termination_fn is None:
        raise ValueError(f"The model saved in {path} had a custom termination_fn, which is not saved: pass it to load()")
    config = dict(state["config"])
    reward_env = state.get("reward_env")
    if reward_fn is None and reward_env is not None:  # the env's built-in observation reward, rebuilt
        reward_fn = observation_reward_fn(reward_env["env_id"], reward_env["env_kwargs"])
    model = cls(
        action_low=arrays.pop("action_low"),
        action_high=arrays.pop("action_high"),
        reward_fn=reward_fn,
        termination_fn=termination_fn,
        **config,
    )
    model.reward_env = reward_env if reward_fn is not None and not state["custom_reward"] else None
    model.custom_termination = bool(state["custom_termination"])
    model.user_seeded = bool(state["user_seeded"])
    model.n_fits = int(state["n_fits"])
    for name, value in arrays.items():
        setattr(model, name, value)
    model.counts = model.counts.astype(np.int64)
    model.horizon = int(state["horizon"])
    model.reward_quadratic = bool(state["reward_quadratic"])
    model.reward_c = float(state["reward_c"])
    model.reward_fit_rmse = None if state["reward_fit_rmse"] is None else float(state["reward_fit_rmse"])
    model.is_fitted = bool(state["is_fitted"])
    model._chol = np.linalg.cholesky(model.covariance) if model.is_fitted else model._chol
    return model
