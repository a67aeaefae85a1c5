"""Per-task success of the scripted experts over the fixed evaluation initial states.

    python -m envs.expert_table                      # all suites, 50 initial states per task
    python -m envs.expert_table --suites goal --inits 10 --markdown docs/ENVS.md

An episode succeeds if the task's predicate holds at any control step before the horizon (LIBERO's
first-success rule). The expert's own randomness (pace, noise) comes from --seed.
"""

from __future__ import annotations

import argparse
import json
import time

import t2vla_jax  # noqa: F401  (JAX set-up first)
import jax
import jax.numpy as jnp
import numpy as np

from envs.env import make_suite
from envs.expert import rollout_expert
from envs.tasks import N_EVAL_INITS, SUITES


def suite_table(name: str, n_inits: int, seed: int, batch: int, physics: dict | None = None):
    env, tasks = make_suite(name, camera_enabled=False, physics=physics)
    horizon = int(tasks.horizon.max())
    f = jax.jit(jax.vmap(lambda k, t, i: rollout_expert(env, k, t, i, horizon)[1]["success"].any()))
    task_id = np.repeat(np.arange(env.n_tasks), n_inits)
    init = np.tile(np.arange(n_inits), env.n_tasks)
    keys = jax.random.split(jax.random.PRNGKey(seed), len(task_id))
    ok = []
    t0 = time.time()
    pad = (-len(task_id)) % batch
    tid_p, init_p = np.concatenate([task_id, task_id[:pad]]), np.concatenate([init, init[:pad]])
    keys_p = jnp.concatenate([keys, keys[:pad]])
    for s in range(0, len(tid_p), batch):
        ok.append(np.asarray(f(keys_p[s:s + batch], jnp.asarray(tid_p[s:s + batch]), jnp.asarray(init_p[s:s + batch]))))
    ok = np.concatenate(ok)[: len(task_id)]
    rates = {env.suite.tasks[t].name: float(ok[task_id == t].mean()) for t in range(env.n_tasks)}
    return rates, time.time() - t0


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--suites", nargs="+", default=list(SUITES), choices=list(SUITES))
    p.add_argument("--inits", type=int, default=N_EVAL_INITS)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--batch", type=int, default=100)
    p.add_argument("--json", default=None)
    p.add_argument("--markdown", default=None, help="write the table to this file")
    args = p.parse_args(argv)
    dev = jax.devices()[0]
    lines = [f"Scripted-expert success over {args.inits} evaluation initial states per task "
             f"(`python -m envs.expert_table --inits {args.inits} --seed {args.seed}`, jax {jax.__version__}, "
             f"{dev.platform} {getattr(dev, 'device_kind', '')}).", "",
             "| suite | task | success |", "| --- | --- | --- |"]
    results = {}
    for name in args.suites:
        rates, sec = suite_table(name, args.inits, args.seed, args.batch)
        results[name] = rates
        for task, r in rates.items():
            lines.append(f"| {name} | {task} | {100 * r:.0f}% |")
        lines.append(f"| {name} | **mean** | **{100 * np.mean(list(rates.values())):.1f}%** |")
        print(f"{name}: mean {100 * np.mean(list(rates.values())):.1f}%, min {100 * min(rates.values()):.0f}% "
              f"({sec:.0f} s)", flush=True)
    table = "\n".join(lines)
    print(table)
    if args.markdown:
        with open(args.markdown, "w") as f:
            f.write(table + "\n")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=1)


if __name__ == "__main__":
    main()
