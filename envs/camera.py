"""A camera made of ``mjx.ray`` casts: RGB from the hit geom's colour, shaded by depth.

No OpenGL is needed, so it runs inside jit/vmap on any backend. One ray per pixel through a pinhole
model; a ray that hits nothing sees the background colour.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

BACKGROUND = np.array([0.18, 0.20, 0.24], np.float32)


def pinhole_rays(pos, target, fov_deg: float, height: int, width: int) -> np.ndarray:
    """Unit ray directions (H * W, 3) of a camera at ``pos`` looking at ``target`` with +z up."""
    pos, target = np.asarray(pos, np.float64), np.asarray(target, np.float64)
    fwd = target - pos
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    half = np.tan(np.deg2rad(fov_deg) / 2)
    v = (1 - (np.arange(height) + 0.5) / height * 2) * half
    u = ((np.arange(width) + 0.5) / width * 2 - 1) * half * width / height
    dirs = fwd[None, None] + u[None, :, None] * right + v[:, None, None] * up
    dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
    return dirs.reshape(-1, 3).astype(np.float32)


def render(model: mjx.Model, data: mjx.Data, origin, dirs, rgba, height: int, width: int,
           near: float = 0.3, far: float = 1.3, bodyexclude=-1) -> jax.Array:
    """(H, W, 3) uint8 image; ``origin`` (3,) may depend on ``data`` (a wrist camera); the geoms of the
    bodies in ``bodyexclude`` are invisible (a wrist camera inside the gripper's own body)."""
    dist, geom = jax.vmap(lambda v: mjx.ray(model, data, origin, v, bodyexclude=bodyexclude))(dirs)
    hit = geom >= 0
    colour = jnp.asarray(rgba)[jnp.maximum(geom, 0), :3]
    shade = 1.0 - 0.55 * jnp.clip((dist - near) / (far - near), 0.0, 1.0)
    rgb = jnp.where(hit[:, None], colour * shade[:, None], jnp.asarray(BACKGROUND))
    return (jnp.clip(rgb, 0, 1) * 255).astype(jnp.uint8).reshape(height, width, 3)
