"""How precisely must a policy perceive the scene? The scripted expert re-run with a blurred view.

The expert reads exact object poses. Here it reads them through a perturbation a camera-driven policy
would suffer: every entity's xy is shifted by Gaussian noise of ``sigma`` mm per axis (fixed over the
episode, drawn per episode), and with ``--yaw-blind`` every object's yaw is read as 0, so the gripper
does not turn to a cube's face. Success is still judged on the true state. If a few millimetres of error
or an unturned gripper already drop success, an image where a cube is ~2 px cannot be enough.

    python -m experiments.expert_tolerance --suite goal --sigmas 0 3 6 10 --inits 20 \
        --json docs/measurements/expert_tolerance/goal.json

With ``--codec-base BASE`` every expert action also goes through what that base's policy can emit before
the env steps it: normalised by the base's action statistics (clipped to their 1st-99th percentiles, the
gripper reduced to its sign), quantised to the discrete policy's bins, and mapped back. A task the
expert solves only with actions outside that set cannot be imitated, however good the policy.

    python -m experiments.expert_tolerance --suite goal --sigmas 0 --no-yaw-blind --inits 20 \
        --codec-base bases/goal_discrete_full --json docs/measurements/expert_tolerance/goal_codec.json
"""
import argparse
import json
import os
import sys
import time

import t2vla_jax  # noqa: F401  (JAX set-up first)


class _BlurredView:
    """The env, except that ``entity_state`` (what the expert reads) is perturbed. Everything else,
    including ``step``'s success check, is the real env's (bound methods of the real object)."""

    def __init__(self, env, xy_offset, yaw_scale):
        self._env, self._xy_offset, self._yaw_scale = env, xy_offset, yaw_scale

    def __getattr__(self, name):
        return getattr(self._env, name)

    def entity_state(self, data):
        pos, yaw, floor, joint_q = self._env.entity_state(data)
        pos = pos.at[:, :2].add(self._xy_offset)
        return pos, yaw * self._yaw_scale, floor, joint_q


class _ThroughCodec:
    """The env, except that ``step`` first passes the action through ``codec`` (a pure function of the
    action): the actions a policy can emit, as opposed to the expert's own."""

    def __init__(self, env, codec):
        self._env, self._codec = env, codec

    def __getattr__(self, name):
        return getattr(self._env, name)

    def step(self, state, action, **kw):
        return self._env.step(state, self._codec(action), **kw)


def policy_codec(meta):
    """Environment action -> the nearest action the base of ``meta`` (its ``policy.json``) can emit."""
    from t2vla_jax.actions import ActionStats
    from t2vla_jax.policies.discrete import actions_to_tokens, tokens_to_actions

    stats = ActionStats.from_json(meta["action_stats"])
    n_bins = meta["policy"].get("n_bins") if meta["policy"]["kind"] == "discrete" else None

    def codec(action):
        a = stats.normalize(action)
        if n_bins:
            a = tokens_to_actions(actions_to_tokens(a, n_bins), n_bins)
        return stats.denormalize(a)
    return codec


def main(argv=None):
    import jax
    import jax.numpy as jnp
    import numpy as np

    from envs.env import make_suite
    from envs.expert import rollout_expert
    from envs.tasks import SUITES

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--suite", default="goal", choices=list(SUITES))
    p.add_argument("--sigmas", type=float, nargs="+", default=[0.0, 3.0, 6.0, 10.0],
                   help="xy noise per axis, millimetres")
    p.add_argument("--inits", type=int, default=20, help="evaluation initial states per task (1..50)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--batch", type=int, default=100)
    p.add_argument("--json", default=None)
    p.add_argument("--no-yaw-blind", action="store_true", help="skip the yaw-blind rows")
    p.add_argument("--codec-base", default=None,
                   help="a base folder: the expert acts through the actions its policy can emit")
    args = p.parse_args(argv)
    if not 1 <= args.inits <= 50:
        p.error(f"--inits must be in 1..50, got {args.inits}")
    if any(s < 0 for s in args.sigmas):
        p.error(f"--sigmas must be >= 0 mm, got {args.sigmas}")

    env, tasks = make_suite(args.suite, camera_enabled=False)
    if args.codec_base:
        from t2vla_jax import checkpoint
        meta = checkpoint.load_policy_meta(args.codec_base)
        if meta["suite"] != args.suite:
            p.error(f"--codec-base {args.codec_base} is a {meta['suite']} base, not {args.suite}")
        acting = _ThroughCodec(env, policy_codec(meta))
    else:
        acting = env
    horizon = int(tasks.horizon.max())
    n_ent = len(env.suite.objects)

    def one(key, task_id, init, sigma_m, yaw_scale):
        k_off, k_run = jax.random.split(key)
        view = _BlurredView(acting, sigma_m * jax.random.normal(k_off, (n_ent, 2)), yaw_scale)
        return rollout_expert(view, k_run, task_id, init, horizon)[1]["success"].any()

    run = jax.jit(jax.vmap(one))
    conds = [(s, yb) for yb in ((False,) if args.no_yaw_blind else (False, True)) for s in args.sigmas]
    tid = np.repeat(np.arange(env.n_tasks), args.inits)
    ini = np.tile(np.arange(args.inits), env.n_tasks)
    rows = []
    t0 = time.time()
    for c, (sigma, blind) in enumerate(conds):
        n = len(tid)
        keys = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(args.seed), c), n)
        ok = []
        for s in range(0, n, args.batch):
            sl = slice(s, min(s + args.batch, n))
            m = sl.stop - sl.start
            pad = args.batch - m  # keep one compiled shape
            f = lambda x: np.concatenate([x, np.repeat(x[:1], pad, 0)]) if pad else x  # noqa: E731
            out = run(jnp.asarray(f(np.asarray(keys[sl]))), jnp.asarray(f(tid[sl])), jnp.asarray(f(ini[sl])),
                      jnp.full((args.batch,), sigma / 1000.0), jnp.full((args.batch,), 0.0 if blind else 1.0))
            ok.append(np.asarray(out)[:m])
        ok = np.concatenate(ok)
        per_task = {env.suite.tasks[t].name: float(ok[tid == t].mean()) for t in range(env.n_tasks)}
        rows.append({"sigma_mm": sigma, "yaw_blind": blind, "mean": float(ok.mean()), "per_task": per_task})
        print(f"sigma {sigma:4.1f} mm  yaw_blind {str(blind):5s}  success {100 * ok.mean():5.1f}%  "
              f"({time.time() - t0:.0f} s)", flush=True)
    names = list(rows[0]["per_task"])
    print("\n| task | " + " | ".join(f"{r['sigma_mm']:g} mm{' yaw-blind' if r['yaw_blind'] else ''}"
                                    for r in rows) + " |")
    print("| --- |" + " ---: |" * len(rows))
    for n_ in names:
        print(f"| {n_} | " + " | ".join(f"{100 * r['per_task'][n_]:.0f}%" for r in rows) + " |")
    print("| **mean** | " + " | ".join(f"**{100 * r['mean']:.1f}%**" for r in rows) + " |")
    if args.json:
        os.makedirs(os.path.dirname(args.json) or ".", exist_ok=True)
        dev = jax.devices()[0]
        with open(args.json, "w") as f:
            json.dump({"command": "python -m experiments.expert_tolerance " + " ".join(argv or sys.argv[1:]),
                       "suite": args.suite, "inits": args.inits, "seed": args.seed, "codec_base": args.codec_base,
                       "device": f"{dev.platform} {getattr(dev, 'device_kind', '')}", "jax": jax.__version__,
                       "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
