"""`Readings` of every simulation of a native `mujoco.batch.Batch`, at once.

The reader returns the quantities at the *current* state (positions and velocities after the
last physics step), the same numbers `tasks.base.readings_from_mjdata` reads from one MjData
and the MJX engine from its data, so that a task sees them whichever engine stepped it.
"""

import mujoco
import mujoco.batch
import numpy as np

from imogic_jax.tasks.base import Readings


def _dense_mass_index(model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Row, column and sparse-storage indices that scatter MuJoCo's sparse M into a dense one."""
    rows, cols, entries = [], [], []
    for row in range(model.nv):
        start = model.M_rowadr[row]
        for offset in range(model.M_rownnz[row]):
            rows.append(row)
            cols.append(model.M_colind[start + offset])
            entries.append(start + offset)
    return np.array(rows), np.array(cols), np.array(entries)


def _dof_chain(model: mujoco.MjModel, body_id: int) -> np.ndarray:
    """The dofs that move `body_id`: its own and its ancestors' (the chain mj_jac walks)."""
    body = body_id
    while body and not model.body_dofnum[body]:  # a welded body moves with its parent
        body = model.body_parentid[body]
    chain = []
    if body:
        dof = model.body_dofadr[body] + model.body_dofnum[body] - 1
        while dof >= 0:
            chain.append(dof)
            dof = model.dof_parentid[dof]
    return np.array(sorted(chain), dtype=int)


class BatchReader:
    """Reads `Readings` (each field with a leading (nsim,) axis) from a long-lived Batch.

    The Batch must be stepped with `stage=mujoco.mjtStage.mjSTAGE_VEL`, which leaves the
    position- and velocity-dependent fields current at the new state. Construct the reader
    before the Batch's first call: a derived field bound between calls reads zero until the
    next one. The Jacobians are formed from the bound `cdof` and `subtree_com` as mj_jac forms
    them, which avoids the second kinematics pass of `Batch.jac`.
    """

    def __init__(self, model: mujoco.MjModel, batch: mujoco.batch.Batch, site_id: int, body_id: int):
        self._batch = batch
        self._site_id = site_id
        self._root_id = model.body_rootid[body_id]
        self._chain = _dof_chain(model, body_id)
        self._nv = model.nv
        self._mass_index = _dense_mass_index(model)
        self._fields = {
            name: batch.bind(name)
            for name in (
                "qpos", "qvel", "site_xpos", "site_xmat", "M", "qfrc_bias", "qfrc_passive", "cdof", "subtree_com"
            )
        }

    def __call__(self) -> Readings:
        """The readings of every simulation at the Batch's current state."""
        fields = self._fields
        nsim, nv = self._batch.nsim, self._nv
        site_pos = fields["site_xpos"][:, self._site_id].copy()
        # mj_jac: for each dof j of the chain, jacr_j = w_j, jacp_j = v_j + w_j x (p - c), with
        # cdof_j = (w_j, v_j) about the subtree centre of mass c of the body's root.
        cdof = fields["cdof"][:, self._chain]  # (nsim, chain, 6)
        offset = site_pos - fields["subtree_com"][:, self._root_id]
        jacp = np.zeros((nsim, 3, nv))
        jacr = np.zeros((nsim, 3, nv))
        jacr[:, :, self._chain] = np.swapaxes(cdof[..., :3], 1, 2)
        linear = cdof[..., 3:] + np.cross(cdof[..., :3], offset[:, None, :])
        jacp[:, :, self._chain] = np.swapaxes(linear, 1, 2)
        rows, cols, entries = self._mass_index
        mass_matrix = np.zeros((nsim, nv, nv))
        mass_matrix[:, rows, cols] = fields["M"][:, entries]
        mass_matrix[:, cols, rows] = fields["M"][:, entries]
        return Readings(
            qpos=fields["qpos"].copy(),
            qvel=fields["qvel"].copy(),
            site_pos=site_pos,
            site_rot=fields["site_xmat"][:, self._site_id].reshape(-1, 3, 3).copy(),
            jacp=jacp,
            jacr=jacr,
            mass_matrix=mass_matrix,
            bias=fields["qfrc_bias"].copy(),
            passive=fields["qfrc_passive"].copy(),
        )
