"""Looking at rollouts: re-render recorded joint trajectories with the ray camera at any resolution and
write them as a GIF grid (PIL; no OpenGL needed)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx


_RENDERERS: dict = {}


def qpos_renderer(env, size: int = 96):
    """The jitted ``(T, B, nq) qpos -> (T, B, size, size, 3)`` frames of ``env``'s camera, one per (env, size)
    and kept, so that every video of a run reuses one compilation (~9 s on CPU)."""
    key = (id(env), size)
    if key not in _RENDERERS:
        base = mjx.make_data(env.sys)

        def one(q):
            data = mjx.kinematics(env.sys, base.replace(qpos=q))
            return env.render(data, size=size)

        _RENDERERS[key] = (env, jax.jit(jax.vmap(jax.vmap(one))))  # the env is kept so that its id stays its own
    return _RENDERERS[key][1]


def render_qpos(env, qpos: jax.Array, size: int = 96) -> np.ndarray:
    """Frames (T, B, size, size, 3) uint8 of recorded joint positions ``qpos`` (T, B, nq)."""
    return np.asarray(qpos_renderer(env, size)(jnp.asarray(qpos, jnp.float32)))


def grid_frames(frames: np.ndarray, cols: int | None = None, pad: int = 2,
                labels: np.ndarray | None = None) -> np.ndarray:
    """(T, B, H, W, 3) -> (T, H', W', 3): the B videos tiled in a grid; ``labels`` (T, B) bool draws a
    green (True) or red (False) border, e.g. success."""
    t, b, h, w, _ = frames.shape
    cols = cols or int(np.ceil(np.sqrt(b)))
    rows = int(np.ceil(b / cols))
    out = np.zeros((t, rows * (h + 2 * pad), cols * (w + 2 * pad), 3), np.uint8)
    for i in range(b):
        r, c = divmod(i, cols)
        y, x = r * (h + 2 * pad), c * (w + 2 * pad)
        if labels is not None:
            colour = np.where(labels[:, i, None], [40, 200, 60], [200, 50, 40]).astype(np.uint8)
            out[:, y:y + h + 2 * pad, x:x + w + 2 * pad] = colour[:, None, None]
        out[:, y + pad:y + pad + h, x + pad:x + pad + w] = frames[:, i]
    return out


def save_gif(frames: np.ndarray, path: str, fps: int = 20, scale: int = 1) -> str:
    """Write (T, H, W, 3) uint8 frames as an animated GIF."""
    from PIL import Image

    images = [Image.fromarray(f) for f in frames]
    if scale > 1:
        images = [im.resize((im.width * scale, im.height * scale), Image.NEAREST) for im in images]
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    return path


def main(argv=None):
    """``python -m envs.render --suite goal --out docs/figures/goal_expert.gif``: one expert episode of
    every task of a suite, tiled, re-rendered at --size, every --stride-th control step."""
    import argparse

    import t2vla_jax  # noqa: F401  (JAX set-up first)
    from envs.env import make_suite
    from envs.expert import rollout_expert

    p = argparse.ArgumentParser(description=main.__doc__)
    p.add_argument("--suite", default="goal")
    p.add_argument("--out", required=True)
    p.add_argument("--size", type=int, default=64)
    p.add_argument("--stride", type=int, default=4)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    env, tasks = make_suite(args.suite, camera_enabled=False)
    n = env.n_tasks
    horizon = int(tasks.horizon.max())
    run = jax.jit(jax.vmap(lambda k, t: rollout_expert(env, k, t, 0, horizon)[1]))
    traj = run(jax.random.split(jax.random.PRNGKey(args.seed), n), jnp.arange(n))
    qpos = jnp.swapaxes(traj["qpos"][:, :: args.stride], 0, 1)  # (T, B, nq)
    success = np.cumsum(np.asarray(traj["success"][:, :: args.stride]).T, axis=0) > 0
    frames = grid_frames(render_qpos(env, qpos, args.size), cols=5, labels=success)
    save_gif(frames, args.out, fps=20 // args.stride * 2)
    print(f"wrote {args.out}: {frames.shape[0]} frames of {frames.shape[2]}x{frames.shape[1]}")


if __name__ == "__main__":
    main()
