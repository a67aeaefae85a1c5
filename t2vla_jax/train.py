"""Entry point: ``python -m t2vla_jax.train``.

The MJX suites (envs/) and the policies (t2vla_jax/policies/) exist; demonstrations, SFT and the
test-time RL trainer arrive with issues 4-5. Until then the main job
runs the T²VLA scoring core (confidence -> local experts -> pool -> DTW hybrid reward -> GRPO advantages)
once on synthetic rollouts, so that a fresh install shows the core working end to end, and says plainly
that the full pipeline is not implemented yet.
"""

from __future__ import annotations

import argparse
import sys

import t2vla_jax  # noqa: F401  (JAX set-up first)


def _core_demo(seed: int) -> None:
    import jax
    import jax.numpy as jnp
    import numpy as np

    from t2vla_jax.confidence import discrete_confidence
    from t2vla_jax.experts import ExpertPool
    from t2vla_jax.scoring import ScoringConfig, score_rollouts

    n_tasks, group, t_max, a_dim = 2, 4, 24, 7
    n = n_tasks * group
    key = jax.random.PRNGKey(seed)
    k1, k2, k3 = jax.random.split(key, 3)
    task = jnp.repeat(jnp.arange(n_tasks), group)
    lengths = jax.random.randint(k1, (n,), t_max // 2, t_max + 1)
    # Synthetic rollouts: a shared reach per task plus noise; the noisier ones are less "confident".
    base = jnp.sin(jnp.linspace(0, 3, t_max))[None, :, None] * (1 + jnp.arange(a_dim))[None, None, :] / a_dim
    noise = jax.random.uniform(k2, (n, 1, 1), minval=0.0, maxval=0.5)
    actions = base + noise * jax.random.normal(k3, (n, t_max, a_dim))
    token_logp = -noise[:, :, 0] * jnp.ones((n, t_max)) * 4.0
    step_mask = jnp.arange(t_max)[None] < lengths[:, None]
    conf = jax.vmap(discrete_confidence)(token_logp, step_mask)
    pool = ExpertPool.empty(n_tasks, 5, t_max, a_dim)
    pool, s = score_rollouts(ScoringConfig(), pool, actions, lengths, conf, task, task,
                             jnp.zeros((n, t_max)), 0.02, 0, n_groups=n_tasks)
    idx, reward, adv = s.expert_index, s.reward, s.advantage
    print(f"{'rollout':>7} {'task':>4} {'len':>4} {'conf':>7} {'reward':>7} {'adv':>6}")
    for i in range(n):
        star = " <- local expert" if int(idx[task[i]]) == i else ""
        print(f"{i:7d} {int(task[i]):4d} {int(lengths[i]):4d} {float(conf[i]):7.3f} {float(reward[i]):7.3f} "
              f"{float(adv[i]):6.2f}{star}")
    assert np.isfinite(np.asarray(adv)).all()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m t2vla_jax.train", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    print("t2vla-jax: the demos / sft / eval / ttrl stages are not yet implemented (the MJX suites and the")
    print("policies exist; demonstrations, SFT and the trainer are issues 4-5). Running the T²VLA scoring core")
    print("on synthetic rollouts:\n")
    _core_demo(args.seed)
    return 0


if __name__ == "__main__":
    sys.exit(main())
