"""`Readings` from each simulator: one MjData, a native `mujoco.batch.Batch`, or MJX.

Every reader returns the quantities at the *current* state (positions and velocities after the
last physics step), so that a task sees the same numbers whichever engine stepped it.
"""

import jax
import jax.numpy as jnp
import mujoco
import mujoco.batch
import numpy as np
from mujoco import mjx

from imogic_jax.tasks.base import Readings


def readings_from_mjdata(
    model: mujoco.MjModel, data: mujoco.MjData, site_id: int, body_id: int
) -> Readings:
    """Readings of one simulation; runs the position and velocity stages on `data` first."""
    mujoco.mj_fwdPosition(model, data)
    mujoco.mj_fwdVelocity(model, data)
    jacp = np.zeros((3, model.nv))
    jacr = np.zeros((3, model.nv))
    mujoco.mj_jacSite(model, data, jacp, jacr, site_id)
    mass_matrix = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, mass_matrix)
    return Readings(
        qpos=data.qpos.copy(),
        qvel=data.qvel.copy(),
        site_pos=data.site_xpos[site_id].copy(),
        site_rot=data.site_xmat[site_id].reshape(3, 3).copy(),
        jacp=jacp,
        jacr=jacr,
        mass_matrix=mass_matrix,
        bias=data.qfrc_bias.copy(),
    )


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

    def __init__(
        self, model: mujoco.MjModel, batch: mujoco.batch.Batch, site_id: int, body_id: int
    ):
        self._batch = batch
        self._site_id = site_id
        self._root_id = model.body_rootid[body_id]
        self._chain = _dof_chain(model, body_id)
        self._nv = model.nv
        self._mass_index = _dense_mass_index(model)
        self._fields = {
            name: batch.bind(name)
            for name in (
                "qpos", "qvel", "site_xpos", "site_xmat", "M", "qfrc_bias", "cdof", "subtree_com"
            )
        }

    def __call__(self) -> Readings:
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
        )


def readings_from_mjx(model: mjx.Model, data: mjx.Data, site_id: int, body_id: int) -> Readings:
    """Readings of one MJX simulation at its current state (jittable, vmappable).

    `mjx.step` computes derived quantities before integrating, so they lag the state by one
    physics step; the kinematics, inertia and bias forces are recomputed here.
    """
    data = mjx.kinematics(model, data)
    data = mjx.com_pos(model, data)
    data = mjx.crb(model, data)
    data = mjx.com_vel(model, data)
    data = mjx.rne(model, data)
    site_pos = data.site_xpos[site_id]
    jacp, jacr = mjx.jac(model, data, site_pos, jnp.asarray(body_id))
    return Readings(
        qpos=data.qpos,
        qvel=data.qvel,
        site_pos=site_pos,
        site_rot=data.site_xmat[site_id].reshape(3, 3),
        jacp=jacp.T,
        jacr=jacr.T,
        mass_matrix=mjx.full_m(model, data),
        bias=data.qfrc_bias,
    )


def as_jax(readings: Readings) -> Readings:
    return jax.tree.map(jnp.asarray, readings)
