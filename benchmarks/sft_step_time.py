"""SFT throughput: steps per second of the behaviour-cloning loop (``sft.train``: batch sampling, shift
augmentation, loss, AdamW, optional weight average), for one policy configuration, on synthetic
demonstrations of the suites' shapes. It plans calibration calls: a variant's SFT steps within a budget.

    python benchmarks/sft_step_time.py --kind flow --flow-expert mlp transformer     # the flow experts
    python benchmarks/sft_step_time.py --kind discrete --size small base --wrist-camera

``sft.train`` runs ``--block-steps`` steps per jitted scan; the first block includes compilation (the
persistent cache is off) and is reported apart; the rate is the median over the later blocks. The data
are random arrays of the real shapes (throughput does not depend on their values).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics

os.environ["T2VLA_NO_COMPILE_CACHE"] = "1"

import t2vla_jax  # noqa: E402,F401
import jax  # noqa: E402
import numpy as np  # noqa: E402


def synthetic_demos(n_episodes: int, steps: int, image_size: int, wrist: bool, seed: int = 0) -> dict:
    """Random demonstrations in ``demos.generate``'s layout (only what ``sft.train`` reads)."""
    from envs import tokenizer

    rng = np.random.default_rng(seed)
    data = {"image": rng.integers(0, 256, (n_episodes, steps, image_size, image_size, 3), np.uint8),
            "proprio": rng.normal(size=(n_episodes, steps, 6)).astype(np.float32),
            "instruction": rng.integers(2, 40, (n_episodes, tokenizer.MAX_TOKENS)).astype(np.int32),
            "action": rng.uniform(-1, 1, (n_episodes, steps, 7)).astype(np.float32),
            "length": np.full((n_episodes,), steps, np.int32),
            "meta": {"action_stats": {"low": [-1.0] * 7, "high": [1.0] * 7, "varies": [True] * 6 + [False]}}}
    if wrist:
        data["wrist_image"] = rng.integers(0, 256, (n_episodes, steps, image_size, image_size, 3), np.uint8)
    return data


def measure(pcfg, data, *, batch_size: int, blocks: int, block_steps: int, ema_decay: float) -> dict:
    from t2vla_jax import sft
    from t2vla_jax.policies import make_policy

    policy = make_policy(pcfg)
    rates = []  # sft.train's own steps/s of each block (the first includes compilation)
    params, _ = sft.train(policy, data, steps=blocks * block_steps, batch_size=batch_size, lr=3e-4,
                          weight_decay=1e-4, warmup=10, log_every=block_steps, seed=0,
                          on_log=lambda step, loss, rate: rates.append(rate), ema_decay=ema_decay)
    n_params = sum(int(np.size(x)) for x in jax.tree_util.tree_leaves(params))
    return {"params": n_params, "first_block_s": round(block_steps / rates[0], 2),
            "steps_per_s": round(statistics.median(rates[1:]), 2), "blocks_timed": len(rates) - 1}


def main(argv=None):
    import dataclasses

    from t2vla_jax.config import POLICY_SIZES, PolicyConfig
    from t2vla_jax.policies.flow import FLOW_EXPERTS

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--kind", choices=["discrete", "flow"], default="flow")
    p.add_argument("--size", nargs="+", choices=POLICY_SIZES, default=["small"])
    p.add_argument("--flow-expert", nargs="+", choices=FLOW_EXPERTS, default=["mlp"])
    p.add_argument("--image-size", type=int, default=32)
    p.add_argument("--wrist-camera", action="store_true")
    p.add_argument("--batch-size", type=int, default=128)
    p.add_argument("--ema-decay", type=float, default=0.999)
    p.add_argument("--blocks", type=int, default=4, help="timed blocks after the first (compiling) one")
    p.add_argument("--block-steps", type=int, default=20)
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    if args.blocks < 1 or args.block_steps < 1:
        raise SystemExit("--blocks and --block-steps must be >= 1")

    data = synthetic_demos(8, 40, args.image_size, args.wrist_camera)
    experts = args.flow_expert if args.kind == "flow" else ["mlp"]
    rows = []
    for size in args.size:
        for expert in experts:
            pcfg = dataclasses.replace(PolicyConfig(), kind=args.kind, size=size, flow_expert=expert)
            r = measure(pcfg, data, batch_size=args.batch_size, blocks=args.blocks + 1,
                        block_steps=args.block_steps, ema_decay=args.ema_decay)
            r.update(kind=args.kind, size=size, flow_expert=expert if args.kind == "flow" else None)
            rows.append(r)
            print(f"{args.kind:8} {size:6} {expert if args.kind == 'flow' else '':11} {r['params'] / 1e6:6.2f} M params  "
                  f"{r['steps_per_s']:7.2f} steps/s  (first block {r['first_block_s']:.1f} s)", flush=True)
    result = {"backend": jax.default_backend(), "device": str(jax.devices()[0].device_kind),
              "host": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
              "batch_size": args.batch_size, "image_size": args.image_size, "wrist_camera": args.wrist_camera,
              "block_steps": args.block_steps, "rows": rows}
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=1)
    return result


if __name__ == "__main__":
    main()
