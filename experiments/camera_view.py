"""What the policy sees: one task's first evaluation state rendered by the env camera at several image
sizes, side by side (docs/figures/camera_goal_push_blue_block_left.png). With ``--wrist``, a second row
shows the wrist camera; ``--expert-steps N`` first runs the scripted expert N steps (the gripper over
the object), so the figure shows what the wrist view adds during the approach.

    python -m experiments.camera_view --suite goal --task push_blue_block_left --sizes 32 64 \
        --out docs/figures/camera_goal_push_blue_block_left.png
    python -m experiments.camera_view --suite goal --task red_cube_on_plate --sizes 32 64 --wrist \
        --expert-steps 20 --out docs/figures/wrist_goal_red_cube_on_plate.png
"""
import argparse
import os

import t2vla_jax  # noqa: F401  (JAX set-up first)


def main(argv=None):
    import jax
    import jax.numpy as jnp
    import matplotlib
    import numpy as np

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from envs.env import make_suite

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--suite", default="goal")
    p.add_argument("--task", default="push_blue_block_left")
    p.add_argument("--init", type=int, default=0, help="which fixed evaluation state")
    p.add_argument("--sizes", type=int, nargs="+", default=[32, 64])
    p.add_argument("--wrist", action="store_true", help="a second row: the wrist camera")
    p.add_argument("--expert-steps", type=int, default=0, help="run the scripted expert this many steps first")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    if args.expert_steps < 0:
        p.error(f"--expert-steps must be >= 0, got {args.expert_steps}")
    from envs.expert import expert_action, init_expert

    rows = 2 if args.wrist else 1
    fig, axes = plt.subplots(rows, len(args.sizes), figsize=(4 * len(args.sizes), 4 * rows), squeeze=False)
    for col, size in enumerate(args.sizes):
        env, _ = make_suite(args.suite, tasks=[args.task], image_size=size, wrist_camera=args.wrist)
        state = env.reset_to(jax.random.PRNGKey(0), jnp.int32(0), jnp.int32(args.init))
        es = init_expert(jax.random.PRNGKey(1), (1.0, 1.0))
        act = jax.jit(lambda s, e, k, env=env: expert_action(env, s, e, k))
        step = jax.jit(lambda s, a, env=env: env.step(s, a, observe=True))
        for t in range(args.expert_steps):
            a, es = act(state, es, jax.random.PRNGKey(t))
            state = step(state, a)
        for row, key in enumerate(["image", "wrist_image"][:rows]):
            axes[row, col].imshow(np.asarray(state.obs[key]), interpolation="nearest")
            view = "agent view" if key == "image" else "wrist view"
            axes[row, col].set_title(f"{args.task}, {view}, {size} px, step {args.expert_steps}")
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    fig.savefig(args.out, dpi=80)
    print(args.out)


if __name__ == "__main__":
    main()
