"""The MJX scene levers, one at a time: control steps/s with the camera and the scripted experts' success.

    python benchmarks/scene_levers.py --suites spatial object --envs 4096                 # GPU: every lever
    python benchmarks/scene_levers.py --suites goal --envs 64 --steps 10 --inits 4 \\
        --levers default iterations=2 substeps=4                                         # a CPU-sized run

A lever is ``KEY=VALUE[,KEY=VALUE...]`` over ``envs.scene.PHYSICS_DEFAULTS`` (Newton iterations, line-search
iterations, physics substeps per 50 ms control step, MJX's caps on candidate geom pairs and contact points);
``default`` is the shipped scene. For each suite and lever it times ``benchmarks/rollout_throughput.py``'s
camera rollout (random actions, the 32 x 32 ray camera every step; median of ``--repeats`` calls after the
compiling one) and runs the scripted experts on ``--inits`` evaluation states per task
(``envs.expert_table``). A lever is usable only if every task's expert success stays >= ``--min-success``
(95% by issue 28's rule); physics that moves the experts may move the bases too, which this does not measure.
The JSON is written after every lever, so a run cut by a time limit keeps what it reached.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

os.environ["T2VLA_NO_COMPILE_CACHE"] = "1"
sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import t2vla_jax  # noqa: E402,F401  (JAX set-up first)
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from envs.env import ManipulationEnv  # noqa: E402
from envs.expert_table import suite_table  # noqa: E402
from envs.scene import physics_options  # noqa: E402
from envs.tasks import SUITES  # noqa: E402

sys.path.insert(0, os.path.dirname(__file__))
from rollout_throughput import make_rollout  # noqa: E402
from scaling_curve import median_time  # noqa: E402

DEFAULT_LEVERS = ["default", "iterations=2", "iterations=1", "ls_iterations=4", "ls_iterations=2",
                  "iterations=2,ls_iterations=4", "substeps=4", "substeps=3", "max_geom_pairs=16",
                  "max_contact_points=32"]


def parse_lever(text: str) -> dict:
    """'default' -> {}; 'iterations=2,substeps=4' -> {'iterations': 2, 'substeps': 4}, validated."""
    if text == "default":
        return {}
    out = {}
    for part in text.split(","):
        key, sep, value = part.partition("=")
        if not sep or not value.strip().lstrip("-").isdigit():
            raise SystemExit(f"--levers: {text!r} is not KEY=INT[,KEY=INT...] or 'default'")
        out[key.strip()] = int(value)
    try:
        physics_options(out)
    except ValueError as e:
        raise SystemExit(f"--levers {text!r}: {e}") from None
    return out


def throughput(suite: str, physics: dict, n_envs: int, steps: int, image: int, repeats: int):
    """(control steps/s, compile_s) of the camera rollout under ``physics``."""
    env = ManipulationEnv(suite, image_size=image, physics=physics)
    fn, _ = make_rollout(env, n_envs, steps, "camera")
    t0 = time.perf_counter()
    jax.block_until_ready(fn(jax.random.PRNGKey(0), None))
    compile_s = time.perf_counter() - t0
    keys = iter(jax.random.split(jax.random.PRNGKey(1), repeats))
    sec = median_time(lambda: fn(next(keys), None), repeats)
    return n_envs * steps / sec, compile_s


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--suites", nargs="+", default=list(SUITES), choices=list(SUITES))
    p.add_argument("--levers", nargs="+", default=DEFAULT_LEVERS)
    p.add_argument("--envs", type=int, default=4096)
    p.add_argument("--steps", type=int, default=50)
    p.add_argument("--image", type=int, default=32)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--inits", type=int, default=50, help="evaluation states per task for the experts' success")
    p.add_argument("--batch", type=int, default=500, help="expert episodes per call")
    p.add_argument("--min-success", type=float, default=0.95)
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    levers = [(text, parse_lever(text)) for text in args.levers]  # every lever checked before any compile
    dev = jax.devices()[0]
    out = {"jax": jax.__version__, "device": getattr(dev, "device_kind", dev.platform), "envs": args.envs,
           "steps": args.steps, "image": args.image, "inits": args.inits, "min_success": args.min_success,
           "date": time.strftime("%Y-%m-%d"), "rows": []}
    print(f"# jax {jax.__version__} on {out['device']}", flush=True)
    for suite in args.suites:
        base = None
        for text, physics in levers:
            rate, compile_s = throughput(suite, physics, args.envs, args.steps, args.image, args.repeats)
            rates, expert_s = suite_table(suite, args.inits, 0, min(args.batch, args.inits * 10), physics or None)
            low = {t: r for t, r in rates.items() if r < args.min_success}
            base = rate if text == "default" else base
            row = dict(suite=suite, lever=text, physics=physics_options(physics), steps_per_s=rate,
                       speedup=rate / base if base else None, compile_s=compile_s,
                       expert_mean=sum(rates.values()) / len(rates), expert_min=min(rates.values()),
                       expert=rates, below_min=low, usable=not low, expert_s=expert_s)
            out["rows"].append(row)
            print(f"{suite:>8} {text:<28} {rate:9.0f} steps/s"
                  + (f" (x{row['speedup']:.2f})" if row["speedup"] else "")
                  + f", compile {compile_s:5.1f} s; experts mean {100 * row['expert_mean']:.1f}%, "
                  f"min {100 * row['expert_min']:.0f}%" + (f", below {args.min_success:.0%}: {low}" if low else ""),
                  flush=True)
            if args.json:
                with open(args.json, "w") as f:
                    json.dump(out, f, indent=1)
    return out


if __name__ == "__main__":
    main()
