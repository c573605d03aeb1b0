"""Forward kinematics of batches of MuJoCo configurations on private ``MjData`` (for state-space rewards and
observations)."""

import mujoco
import numpy as np


def unique_rows(qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """
    Distinct rows of a batch of joint positions, for forward kinematics once per distinct configuration: the
    finite-difference stencils of the model-based code perturb velocities and actions as often as positions, and
    those rows share a configuration.

    :param qpos: (B, nq)
    :return: the distinct rows (U, nq) and, for each input row, its index among them (B,)
    """
    if len(qpos) <= 2:
        return qpos, np.arange(len(qpos))
    distinct, inverse = np.unique(qpos, axis=0, return_inverse=True)
    return distinct, inverse.reshape(-1)


class Kinematics:
    """
    ``mj_kinematics`` on a private ``MjData``, once per distinct configuration of a batch. (Skipping a repeat of the
    configuration it already holds is slower on these small models: the comparison costs more than the
    kinematics.)

    :param model: the MuJoCo model
    """

    def __init__(self, model: mujoco.MjModel) -> None:
        self.model = model
        self.data = mujoco.MjData(model)
        # Views fetched once: pybind attribute access costs about as much as the kinematics of a small model.
        self._qpos = self.data.qpos

    def gather(self, qpos: np.ndarray, fields: list[tuple[np.ndarray, np.ndarray | list[int]]]) -> list[np.ndarray]:
        """
        :param qpos: (B, nq) configurations
        :param fields: (view of an MjData array of this object's ``data``, e.g. ``data.site_xpos``, row ids) pairs
        :return: one array per field, (B, len(ids), *row shape)
        """
        distinct, inverse = unique_rows(np.atleast_2d(qpos))
        out = [np.empty((len(distinct), len(ids), *view.shape[1:])) for view, ids in fields]
        for i in range(len(distinct)):
            self._qpos[:] = distinct[i]
            mujoco.mj_kinematics(self.model, self.data)
            for j, (view, ids) in enumerate(fields):
                out[j][i] = view[ids]
        return [array[inverse] for array in out]
