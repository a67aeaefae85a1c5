"""Success predicates evaluated in JAX on the simulator state (for evaluation, the oracle and monitoring
only: nothing a policy or the self-reward path reads)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs.tasks import PREDICATES

PRESSED_DEPTH = 0.008  # button travel (m) that counts as pressed
ON_XY_MARGIN, ON_Z_TOL = 0.004, 0.012


def yaw_from_quat(q):
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def _in_frame(d, yaw):
    """Planar offset ``d`` (..., 2) expressed in a frame rotated by ``yaw``."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    return jnp.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], -1)


def pred_on(pa, pb, yaw_b, half_a, half_b):
    """A rests on top of B: A's centre over B's top face, A's bottom at B's top."""
    local = _in_frame(pa[:2] - pb[:2], yaw_b)
    over = jnp.all(jnp.abs(local) <= half_b[:2] + ON_XY_MARGIN)
    gap = pa[2] - half_a[2] - (pb[2] + half_b[2])
    return over & (gap > -ON_Z_TOL) & (gap < ON_Z_TOL)


def pred_in(pa, pc, yaw_c, half_c, floor_z):
    """A's centre is inside container C's inner box (half extents ``half_c`` above ``floor_z``)."""
    local = _in_frame(pa[:2] - pc[:2], yaw_c)
    return jnp.all(jnp.abs(local) <= half_c[:2]) & (pa[2] < floor_z + 2 * half_c[2])


def pred_lifted(pa, half_a, height):
    return pa[2] - half_a[2] > height


def pred_opened(q, dist):
    return q > dist


def pred_pressed(q):
    return q < -PRESSED_DEPTH


def pred_at(pa, half_a, region):
    x0, x1, y0, y1 = region[0], region[1], region[2], region[3]
    return (pa[0] > x0) & (pa[0] < x1) & (pa[1] > y0) & (pa[1] < y1) & (pa[2] < half_a[2] + 0.01)


def clause_holds(kind, a, b, param, pos, yaw, half, floor_z, joint_q):
    """One clause, selected by ``kind`` (index into PREDICATES) at run time."""
    pa, pb = pos[a], pos[jnp.maximum(b, 0)]
    results = jnp.stack([
        pred_on(pa, pb, yaw[jnp.maximum(b, 0)], half[a], half[jnp.maximum(b, 0)]),
        pred_in(pa, pb, yaw[jnp.maximum(b, 0)], half[jnp.maximum(b, 0)], floor_z[jnp.maximum(b, 0)]),
        pred_lifted(pa, half[a], param[0]),
        pred_opened(joint_q[a], param[0]),
        pred_pressed(joint_q[a]),
        pred_at(pa, half[a], param),
    ])
    assert results.shape[0] == len(PREDICATES)
    return results[jnp.maximum(kind, 0)]


def clauses_hold(clause_type, clause_a, clause_b, clause_param, pos, yaw, half, floor_z, joint_q):
    """(MAX_CLAUSES,) bool: each of a task's clauses; unused ones (clause_type < 0) count as holding."""
    holds = jax.vmap(clause_holds, in_axes=(0, 0, 0, 0, None, None, None, None, None))(
        clause_type, clause_a, clause_b, clause_param, pos, yaw, half, floor_z, joint_q)
    return jnp.where(clause_type >= 0, holds, True)
