"""Shared helpers of the benchmarks: machine/version metadata and result writing."""

import json
import os
import platform
import shlex
import subprocess
import sys
from typing import Any

RESULTS_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as file:
            for line in file:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def metadata(device: str = "cpu") -> dict[str, Any]:
    """Exact command, package versions and machine of a benchmark run."""
    import gymnasium
    import mujoco
    import stable_baselines3
    import torch

    import sb3_naf

    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=False).stdout
    except OSError:
        commit = ""
    meta: dict[str, Any] = {
        "command": "python " + " ".join(shlex.quote(arg) for arg in sys.argv),
        "git_commit": commit.strip() or None,
        "versions": {
            "sb3_naf": sb3_naf.__version__,
            "stable_baselines3": stable_baselines3.__version__,
            "torch": torch.__version__,
            "gymnasium": gymnasium.__version__,
            "mujoco": mujoco.__version__,
            "python": platform.python_version(),
        },
        "machine": {
            "cpu": cpu_model(),
            "cores": os.cpu_count(),
            "platform": platform.platform(),
            "torch_threads": torch.get_num_threads(),
            "device": device,
        },
    }
    if device.startswith("cuda") and torch.cuda.is_available():
        meta["machine"]["gpu"] = torch.cuda.get_device_name(0)
    return meta


def write_json(path: str, data: Any) -> None:
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as file:
        json.dump(data, file, indent=2)


def markdown_table(header: list[str], rows: list[list[Any]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(cell) for cell in row) + " |" for row in rows]
    return "\n".join(lines)


def meta_markdown(meta: dict[str, Any]) -> str:
    versions = ", ".join(f"{key} {value}" for key, value in meta["versions"].items())
    machine = meta["machine"]
    return (
        f"Command: `{meta['command']}`  \n"
        f"Commit: {meta.get('git_commit')}  \n"
        f"Versions: {versions}  \n"
        f"Machine: {machine['cpu']}, {machine['cores']} cores, torch threads {machine['torch_threads']}, "
        f"device {machine['device']}{', ' + machine['gpu'] if 'gpu' in machine else ''}"
    )


def budget_evaluation(samples: Any, budget: int, eval_every: int, record: Any) -> Any:
    """
    An SB3 callback that calls ``record(model, n_samples)`` every ``eval_every`` real samples and stops the run at
    ``budget`` real samples. ``samples(model)`` counts the real samples (the algorithm's and MPC's). Checked after
    every step and at every rollout end, so put it after an ``MPCEpisodeCallback``, whose episodes are written then.
    """
    from stable_baselines3.common.callbacks import BaseCallback

    class BudgetEvaluation(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.next_eval = eval_every

        def _check(self) -> None:
            while samples(self.model) >= self.next_eval:
                record(self.model, samples(self.model))
                self.next_eval += eval_every

        def _on_step(self) -> bool:
            self._check()
            return samples(self.model) < budget

        def _on_rollout_end(self) -> None:
            self._check()

    return BudgetEvaluation()


def benchmark_mpc_factory() -> Any:
    """
    The benchmarks' MPC controller on the true model (the MPC-x rows, ``canada2d_*``, ``mpc.py``'s defaults): H = 20,
    one iLQG iteration per control step, 5 line-search steps, forward differences.

    :return: ``env -> controller`` (:func:`sb3_naf.callbacks.default_mpc_factory`)
    """
    import numpy as np

    from sb3_naf.callbacks import default_mpc_factory

    return default_mpc_factory(
        horizon=20, iterations=1, ilqg_kwargs={"alphas": 10 ** np.linspace(0, -3, 5)}, fd_method="forward"
    )
