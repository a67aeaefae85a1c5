"""Film one task's episodes of a base, or of a test-time RL run's checkpoint started from it: the first
``--inits`` fixed initial states, decoded greedily (what evaluation measures) or sampled at
``--temperature``. Writes ``<tag>.gif`` (the episodes tiled, each framed green once it has succeeded),
``<tag>_sheet.png`` (the same episodes at a few moments, one row per episode, to look at without a player)
and ``<tag>.json`` (per-episode success, first successful step, and where each movable object started, ended
and how high it went).

    python -m experiments.film_checkpoint --base bases/goal_discrete_full --task blue_block_on_plate \
        --checkpoint runs/gfc/cpu_gf_t2vla_s0:10 --inits 8 --out docs/figures/collapse

The episodes are the same fixed states for every checkpoint of a base (selection states unless ``--states
evaluation``), so a base's film and a checkpoint's can be compared episode by episode.
"""
import argparse
import json
import os

import t2vla_jax  # noqa: F401  (JAX set-up first)


MOMENTS = 6  # frames per episode on a contact sheet


def sheet(frames, labels, moments: int = MOMENTS):
    """(T, B, H, W, 3) frames -> one (B * H', moments * W', 3) image: each episode's row at ``moments``
    evenly spaced steps, bordered green where it has succeeded by then, red where not."""
    import numpy as np

    from envs.render import grid_frames

    t = frames.shape[0]
    picks = np.linspace(0, t - 1, moments).round().astype(int)
    rows = [grid_frames(frames[picks, b][None], cols=moments, labels=labels[picks, b][None])[0]
            for b in range(frames.shape[1])]
    return np.concatenate(rows, axis=0)


def object_paths(env, qpos) -> dict:
    """Per movable object, per episode: its position (x, y, z in metres) at the start and the end, and its
    highest z, from the recorded joint positions ``qpos`` (B, T, nq): where things went, in numbers."""
    import numpy as np

    pos = np.asarray(env.movable_positions(qpos))  # (B, T, n_movable, 3)
    return {o.name: {"start": pos[:, 0, i].round(4).tolist(), "end": pos[:, -1, i].round(4).tolist(),
                     "max_z": pos[:, :, i, 2].max(axis=1).round(4).tolist()}
            for i, o in enumerate(env.suite.movables)}


def main(argv=None):
    import jax
    import numpy as np
    from PIL import Image

    from envs.env import make_suite, observation_spec
    from envs.render import grid_frames, render_qpos, save_gif
    from experiments.sampling_gap import checkpoint_params
    from t2vla_jax import checkpoint, evaluate
    from t2vla_jax.actions import ActionStats
    from t2vla_jax.config import PolicyConfig
    from t2vla_jax.policies import make_policy

    p = argparse.ArgumentParser(prog="python -m experiments.film_checkpoint", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--base", required=True, help="a policy folder written by calibrate or the sft stage")
    p.add_argument("--checkpoint", default=None, metavar="RUN_DIR:EPOCH",
                   help="film the policy of a test-time RL run's checkpoint (started from --base) instead")
    p.add_argument("--task", required=True, help="the base's task to film")
    p.add_argument("--inits", type=int, default=8, help="fixed initial states filmed (the first ones)")
    p.add_argument("--states", choices=("selection", "evaluation"), default="selection")
    p.add_argument("--temperature", type=float, default=None,
                   help="sample at this temperature (flow: its noise level) instead of decoding greedily")
    p.add_argument("--seed", type=int, default=0, help="sampling seed")
    p.add_argument("--size", type=int, default=96, help="pixels of each frame")
    p.add_argument("--stride", type=int, default=4, help="film every stride-th control step")
    p.add_argument("--tag", default=None, help="file names' stem (default: base or run, epoch, decoding)")
    p.add_argument("--out", required=True, help="folder the files are written to")
    args = p.parse_args(argv)

    meta = checkpoint.load_policy_meta(args.base)
    if args.task not in meta["tasks"]:
        raise SystemExit(f"--task: {args.task!r} is not a task of this base; its tasks are {meta['tasks']}")
    if args.inits < 1 or args.stride < 1 or args.size < 8:
        raise SystemExit("--inits and --stride must be >= 1 and --size >= 8")
    policy = make_policy(PolicyConfig(**meta["policy"]))
    wrist = meta.get("wrist_camera", False)
    env, _ = make_suite(meta["suite"], image_size=meta["image_size"], tasks=[args.task], wrist_camera=wrist)
    params = checkpoint.load_policy(args.base, checkpoint.params_like(policy, observation_spec(meta["image_size"], wrist)))
    stats = ActionStats.from_json(meta["action_stats"])
    run_dir, _, epoch = (args.checkpoint or "").rpartition(":")
    if args.checkpoint:
        # the run's state (its expert pool is per task) is restored with the run's own tasks
        from t2vla_jax.config import load_config

        run_cfg = load_config(os.path.join(run_dir, "config.yaml"))
        run_env, _ = make_suite(meta["suite"], image_size=meta["image_size"],
                                tasks=run_cfg.env.tasks or meta["tasks"], wrist_camera=wrist)
        params = checkpoint_params(args.checkpoint, run_env, policy, stats, params)
    sample = args.temperature is not None
    evaluator = evaluate.make_evaluator(env, policy, stats, n_inits=args.inits, states=args.states, sample=sample,
                                        film=list(range(args.inits)))
    if sample:
        success, first, qpos = evaluator(params, args.temperature, jax.random.PRNGKey(args.seed))
    else:
        success, first, qpos = evaluator(params)
    success, first = np.asarray(success), np.asarray(first)
    q = np.swapaxes(np.asarray(qpos)[:, ::args.stride], 0, 1)  # (T, B, nq)
    steps = np.arange(q.shape[0])[:, None] * args.stride
    labels = (steps >= first[None]) & success[None]
    frames = render_qpos(env, q, args.size)
    who = (f"{os.path.basename(os.path.normpath(run_dir))}_epoch{epoch}" if args.checkpoint
           else os.path.basename(os.path.normpath(args.base)))
    tag = args.tag or f"{who}_{args.task}_" + (f"T{args.temperature:g}_seed{args.seed}" if sample else "greedy")
    os.makedirs(args.out, exist_ok=True)
    save_gif(grid_frames(frames, labels=labels), os.path.join(args.out, f"{tag}.gif"), fps=10)
    Image.fromarray(sheet(frames, labels)).save(os.path.join(args.out, f"{tag}_sheet.png"))
    result = {"base": args.base, "checkpoint": args.checkpoint, "task": args.task, "states": args.states,
              "inits": args.inits, "decoding": f"sampled at {args.temperature:g} (seed {args.seed})" if sample else "greedy",
              "success": success.astype(int).tolist(), "first_success_step": first.astype(int).tolist(),
              "stride": args.stride, "device": str(jax.devices()[0].device_kind),
              "objects": object_paths(env, np.asarray(qpos))}
    with open(os.path.join(args.out, f"{tag}.json"), "w") as f:
        json.dump(result, f, indent=1)
    print(f"{tag}: {int(success.sum())}/{success.size} succeed; files in {args.out}", flush=True)
    return result


if __name__ == "__main__":
    main()
