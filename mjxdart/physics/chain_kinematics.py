"""`mjx.kinematics` written out body by body, with scalar arithmetic only.

MJX's kinematics (mjx/_src/smooth.py) runs `scan.body_tree`: one vmapped group of bodies per tree
depth, its results concatenated and gathered for the next depth, and its small vector products
(`jp.dot` in `math.rotate`, `jp.outer` in `math.quat_to_mat`) as dot operations. For this scene's
arm, a chain of single bodies, XLA:CPU compiles that to 148 fusions and 32 dots at the 1/8 ms step
(benchmarks/README.md, `profile_step.py --count-ops`): a long sequence of short kernels on a GPU.

`kinematics(m, d)` computes the same fields (qpos with free and ball quaternions normalized,
xanchor, xaxis, xpos, xquat, xmat, xipos, ximat, geom_xpos, geom_xmat, site_xpos, site_xmat) in
body order, parent before child (MuJoCo's body order guarantees it), every vector product written
as scalar multiply-adds, so that under `vmap` the whole chain is elementwise over the lanes and
XLA can fuse it into few passes. The formulas are MJX's (mj_kinematics): the same values to float
rounding (tests/test_chain_kinematics.py holds them to mjx.kinematics in float64).

Shapes are mjx.Data's (one lane; vmap for a batch). A mocap body with children is not covered
(`supported(m)`). Not yet measured on a GPU, so nothing calls it by default.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from mujoco import mjx


def supported(m: mjx.Model) -> str | None:
    """Why `kinematics` does not cover model m, or None when it does (a mocap body with children:
    MJX poses those children from the body's model pose, C MuJoCo from its mocap pose)."""
    mocap = np.nonzero(np.asarray(m.body_mocapid) >= 0)[0]
    if np.isin(np.asarray(m.body_parentid)[1:], mocap).any():
        return "a mocap body has children"
    return None


def _qmul(a, b):  # quaternion product a * b, (w, x, y, z) tuples of scalars
    return (a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
            a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
            a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
            a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0])  # fmt: skip


def _rotate(v, q):  # v rotated by the unit quaternion q: 2 (u.v) u + (s^2 - u.u) v + 2 s (u x v)
    s, u = q[0], q[1:]
    uv = u[0] * v[0] + u[1] * v[1] + u[2] * v[2]
    k = s * s - (u[0] * u[0] + u[1] * u[1] + u[2] * u[2])
    cross = (u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0])
    return tuple(2 * uv * u[i] + k * v[i] + 2 * s * cross[i] for i in range(3))


def _mat(q):  # the rotation matrix of the quaternion q (MJX's math.quat_to_mat), (3, 3)
    w, x, y, z = q
    rows = ((w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)),
            (2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)),
            (2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z))  # fmt: skip
    return jnp.stack([jnp.stack(r) for r in rows])


def _normalized(q):  # MJX's math.normalize: q / (|q| + 1e-6 [|q| == 0])
    n = jnp.sqrt(sum(c * c for c in q))
    n = n + 1e-6 * (n == 0.0)
    return tuple(c / n for c in q)


def _const(x):  # model constants as Python tuples of scalars (traced model fields stay arrays)
    return tuple(x[i] for i in range(len(x)))


def kinematics(m: mjx.Model, d: mjx.Data) -> mjx.Data:
    """`mjx.kinematics(m, d)` for a model `supported(m)` covers (module docstring): d with qpos
    (quaternions normalized), xanchor, xaxis (njnt, 3), xpos, xipos (nbody, 3), xquat (nbody, 4),
    xmat, ximat (nbody, 3, 3), geom_xpos/geom_xmat and site_xpos/site_xmat set."""
    reason = supported(m)
    if reason is not None:
        raise ValueError(f"chain_kinematics: {reason}")
    jnt_type = np.asarray(m.jnt_type)
    jnt_bodyid, qposadr = np.asarray(m.jnt_bodyid), np.asarray(m.jnt_qposadr)
    parent = np.asarray(m.body_parentid)
    qpos = d.qpos
    q = [qpos[i] for i in range(qpos.shape[0])]
    pos, quat = [None] * m.nbody, [None] * m.nbody
    zero = jnp.zeros((), qpos.dtype)
    pos[0], quat[0] = (zero, zero, zero), (zero + 1, zero, zero, zero)
    anchors, axes = [None] * m.njnt, [None] * m.njnt
    for b in range(1, m.nbody):
        p = tuple(pos[parent[b]][i] + r for i, r in enumerate(_rotate(_const(m.body_pos[b]), quat[parent[b]])))
        r = _qmul(quat[parent[b]], _const(m.body_quat[b]))
        for j in np.nonzero(jnt_bodyid == b)[0]:
            a, t = int(qposadr[j]), jnt_type[j]
            jpos, jaxis = _const(m.jnt_pos[j]), _const(m.jnt_axis[j])
            if t == mjx.JointType.FREE:
                anchors[j], axes[j] = (q[a], q[a + 1], q[a + 2]), (zero, zero, zero + 1)
                p, r = (q[a], q[a + 1], q[a + 2]), _normalized(q[a + 3 : a + 7])
                q[a + 3 : a + 7] = r
                continue
            anchor = tuple(c + p[i] for i, c in enumerate(_rotate(jpos, r)))
            anchors[j], axes[j] = anchor, _rotate(jaxis, r)
            if t == mjx.JointType.BALL:
                qloc = _normalized(q[a : a + 4])
                q[a : a + 4] = qloc
                r = _qmul(r, qloc)
                p = tuple(anchor[i] - c for i, c in enumerate(_rotate(jpos, r)))
            elif t == mjx.JointType.HINGE:
                half = 0.5 * (q[a] - m.qpos0[a])
                s = jnp.sin(half)
                r = _qmul(r, (jnp.cos(half), jaxis[0] * s, jaxis[1] * s, jaxis[2] * s))
                p = tuple(anchor[i] - c for i, c in enumerate(_rotate(jpos, r)))
            else:  # slide
                p = tuple(p[i] + axes[j][i] * (q[a] - m.qpos0[a]) for i in range(3))
        pos[b], quat[b] = p, r
    for b in np.nonzero(np.asarray(m.body_mocapid) >= 0)[0]:  # MJX's order: after the tree, before the frames
        k = int(m.body_mocapid[b])
        pos[b], quat[b] = _const(d.mocap_pos[k]), _normalized(_const(d.mocap_quat[k]))
    def stacked(rows, shape):  # per-frame arrays (or tuples of scalars) as one (n, *shape) array
        return jnp.stack([jnp.stack(r) if isinstance(r, tuple) else r for r in rows]) if rows else jnp.zeros((0, *shape), qpos.dtype)

    def local_to_global(bodies, lpos, lquat):  # poses of frames fixed in `bodies` at lpos, lquat
        gpos = [tuple(pos[b][i] + c for i, c in enumerate(_rotate(_const(lpos[k]), quat[b]))) for k, b in enumerate(bodies)]
        gmat = [_mat(_qmul(quat[b], _const(lquat[k]))) for k, b in enumerate(bodies)]
        return stacked(gpos, (3,)), stacked(gmat, (3, 3))

    xipos, ximat = local_to_global(range(m.nbody), m.body_ipos, m.body_iquat)
    d = d.replace(qpos=jnp.stack(q), xanchor=stacked(anchors, (3,)), xaxis=stacked(axes, (3,)), xpos=stacked(pos, (3,)),
                  xquat=stacked(quat, (4,)), xmat=stacked([_mat(r) for r in quat], (3, 3)), xipos=xipos, ximat=ximat)  # fmt: skip
    if m.ngeom:
        geom_xpos, geom_xmat = local_to_global(np.asarray(m.geom_bodyid), m.geom_pos, m.geom_quat)
        d = d.replace(geom_xpos=geom_xpos, geom_xmat=geom_xmat)
    if m.nsite:
        site_xpos, site_xmat = local_to_global(np.asarray(m.site_bodyid), m.site_pos, m.site_quat)
        d = d.replace(site_xpos=site_xpos, site_xmat=site_xmat)
    return d
