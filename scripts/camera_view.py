"""What the policy sees: one task's first evaluation state rendered by the env camera at several image
sizes, side by side (docs/figures/camera_goal_push_blue_block_left.png).

    python scripts/camera_view.py --suite goal --task push_blue_block_left --sizes 32 64 \
        --out docs/figures/camera_goal_push_blue_block_left.png
"""
import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import t2vla_jax  # noqa: E402,F401  (JAX set-up first)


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
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    fig, axes = plt.subplots(1, len(args.sizes), figsize=(4 * len(args.sizes), 4), squeeze=False)
    for ax, size in zip(axes[0], args.sizes):
        env, _ = make_suite(args.suite, tasks=[args.task], image_size=size)
        state = env.reset_to(jax.random.PRNGKey(0), jnp.int32(0), jnp.int32(args.init))
        ax.imshow(np.asarray(state.obs["image"]), interpolation="nearest")
        ax.set_title(f"{args.suite}/{args.task}, {size} x {size} px")
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    fig.savefig(args.out, dpi=80)
    print(args.out)


if __name__ == "__main__":
    main()
