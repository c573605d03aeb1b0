"""
The file format of :meth:`EnsembleModel.save <sb3_naf.dynamics.EnsembleModel.save>` and
:meth:`~sb3_naf.dynamics.EnsembleModel.load`: a ``torch.save`` of plain data (tensors, numbers, strings, dicts), loadable
with ``weights_only=True``.
"""

import importlib
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch as th
from gymnasium import spaces

if TYPE_CHECKING:
    from sb3_naf.dynamics.ensemble import EnsembleModel

#: Version of the dict written by :meth:`EnsembleModel.save <sb3_naf.dynamics.EnsembleModel.save>`.
SAVE_FORMAT = 1


def class_path(cls: type) -> str:
    """:return: ``module.QualName`` of a class (what :func:`import_class` reads)"""
    return f"{cls.__module__}.{cls.__qualname__}"


def import_class(path: str) -> type:
    """
    :param path: ``module.QualName`` written by :func:`class_path`
    :return: the class
    :raises ValueError: when it cannot be imported
    """
    module, _, name = path.rpartition(".")
    try:
        obj: Any = importlib.import_module(module)
        for part in name.split("."):
            obj = getattr(obj, part)
    except (ImportError, AttributeError) as error:
        raise ValueError(f"Cannot import the activation class {path!r} of the saved model") from error
    return obj


def constructor_args(model: "EnsembleModel") -> dict[str, Any]:
    """:return: the constructor arguments that rebuild ``model`` (without its spaces, functions and device)"""
    return {
        "n_members": model.n_members,
        "n_elites": model.n_elites,
        "hidden_sizes": list(model.hidden_sizes),
        "activation_fn": class_path(model.activation_fn),
        "learning_rate": model.learning_rate,
        "weight_decay": model.weight_decay,
        "batch_size": model.batch_size,
        "logvar_penalty": model.logvar_penalty,
        "env_id": model.env_id,
        "env_kwargs": dict(model.env_kwargs),
        "reward_fn": "known" if model.reward_source == "known" else None,
        "deterministic": model.deterministic,
        "anchored_imagination": model.anchored_imagination,
        "seed": model._seed,
    }


def write(model: "EnsembleModel", path: str | Path) -> None:
    """
    Write a model's spaces, constructor arguments, weights, optimizer state, standardisation, elites and flags.

    :param model: the model
    :param path: file path
    """
    spaces_data = {
        name: {"low": th.as_tensor(space.low), "high": th.as_tensor(space.high), "dtype": str(space.dtype)}
        for name, space in (("observation_space", model.observation_space), ("action_space", model.action_space))
    }
    th.save(
        {
            "format": SAVE_FORMAT,
            "spaces": spaces_data,
            "constructor": constructor_args(model),
            "custom_termination": model.custom_termination,
            "custom_reward": model.reward_source == "custom",
            "user_seeded": model.user_seeded,
            "network": model.network.state_dict(),
            "optimizer": model.optimizer.state_dict(),
            "normalisation": {
                "input_mean": model.input_mean,
                "input_std": model.input_std,
                "target_mean": model.target_mean,
                "target_std": model.target_std,
            },
            "elites": th.as_tensor(model.elites),
            "fitted": model.fitted,
        },
        path,
    )


def read(
    path: str | Path, termination_fn: Any, reward_fn: Any
) -> tuple[dict[str, Any], spaces.Box, spaces.Box, dict[str, Any]]:
    """
    Read and check a file written by :func:`write`.

    :param path: file path
    :param termination_fn: the ``termination_fn`` passed to ``load`` (None: none)
    :param reward_fn: the ``reward_fn`` passed to ``load`` (None: none; else it replaces the saved one)
    :return: the saved dict, the observation space, the action space and the constructor's other arguments
    :raises ValueError: for another format, or a custom function the model had that is not passed again
    """
    # On the CPU first: the spaces and elites become numpy arrays; load_state_dict copies onto the model's device.
    data = th.load(path, map_location="cpu", weights_only=True)
    if data.get("format") != SAVE_FORMAT:
        raise ValueError(f"{path} is not an EnsembleModel file of format {SAVE_FORMAT}")
    if data["custom_termination"] and termination_fn is None:
        raise ValueError(f"The model saved in {path} had a custom termination_fn, which is not saved: pass it to load()")
    if data.get("custom_reward", False) and reward_fn is None:
        raise ValueError(f"The model saved in {path} had a custom reward_fn, which is not saved: pass it to load()")
    box = {
        name: spaces.Box(low=item["low"].numpy(), high=item["high"].numpy(), dtype=np.dtype(item["dtype"]))
        for name, item in data["spaces"].items()
    }
    kwargs: dict[str, Any] = dict(data["constructor"])
    kwargs["activation_fn"] = import_class(kwargs["activation_fn"])
    if reward_fn is not None:
        kwargs["reward_fn"] = reward_fn
    return data, box["observation_space"], box["action_space"], kwargs


def restore(model: "EnsembleModel", data: dict[str, Any]) -> None:
    """
    Give a model built from the saved constructor arguments the saved weights, optimizer state, standardisation,
    elites and flags; it is left in eval mode.

    :param model: the rebuilt model
    :param data: the dict returned by :func:`read`
    """
    model.custom_termination = bool(data["custom_termination"])
    model.user_seeded = bool(data["user_seeded"])
    model.network.load_state_dict(data["network"])
    model.optimizer.load_state_dict(data["optimizer"])
    for name, value in data["normalisation"].items():
        setattr(model, name, value.to(model.device))
    model.elites = data["elites"].numpy()
    model.fitted = bool(data["fitted"])
    model.network.eval()
