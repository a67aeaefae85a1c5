"""Confidence-driven dual experts: the per-task local pseudo-expert (Eq. 6) and the global pool (Eq. 7).

Only the confidence scores decide who is an expert; nothing here can see an environment signal.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

Array = jax.Array


def elect_local_experts(task_ids: Array, conf: Array, valid: Array, n_tasks: int) -> tuple[Array, Array]:
    """Eq. 6: for each task l, the index of the most confident valid rollout of that task in the batch.

    Args:
      task_ids: (N,) int task of each rollout.
      conf: (N,) confidence c_i.
      valid: (N,) bool; invalid rollouts (padding, non-finite confidence) are never elected.
      n_tasks: static number of tasks.
    Returns:
      index: (n_tasks,) int32 rollout index (0 where the task is absent; ties go to the lowest index).
      present: (n_tasks,) bool, whether task l has any valid rollout in the batch.
    """
    member = (task_ids[None, :] == jnp.arange(n_tasks)[:, None]) & valid[None, :] & jnp.isfinite(conf)[None, :]
    scores = jnp.where(member, conf[None, :], -jnp.inf)
    present = jnp.any(member, axis=1)
    index = jnp.where(present, jnp.argmax(scores, axis=1), 0).astype(jnp.int32)
    return index, present


@struct.dataclass
class ExpertPool:
    """Per-task top-K memory of past local experts, as fixed-size arrays (a pytree inside the TrainState).

    Entry (l, k) is meaningful only where ``valid[l, k]``; entries are kept sorted by confidence, best
    first, so slot 0 holds c_max and the last valid slot c_min.
    """

    actions: Array  # (n_tasks, K, T_max, A) expert action sequences, padded
    length: Array  # (n_tasks, K) int32 valid steps
    conf: Array  # (n_tasks, K) confidence of each entry
    valid: Array  # (n_tasks, K) bool
    epoch_added: Array  # (n_tasks, K) int32 epoch at which the entry was inserted

    @classmethod
    def empty(cls, n_tasks: int, K: int, T_max: int, A: int, dtype=jnp.float32) -> "ExpertPool":
        if min(n_tasks, K, T_max, A) < 1:
            raise ValueError(f"ExpertPool.empty needs positive sizes, got n_tasks={n_tasks}, K={K}, "
                             f"T_max={T_max}, A={A}")
        return cls(
            actions=jnp.zeros((n_tasks, K, T_max, A), dtype),
            length=jnp.zeros((n_tasks, K), jnp.int32),
            conf=jnp.full((n_tasks, K), -jnp.inf, jnp.float32),
            valid=jnp.zeros((n_tasks, K), bool),
            epoch_added=jnp.full((n_tasks, K), -1, jnp.int32),
        )

    @property
    def capacity(self) -> int:
        return self.conf.shape[1]

    def insert(self, task_present: Array, actions: Array, lengths: Array, conf: Array, epoch: Array) -> "ExpertPool":
        """Eq. 7: P_l <- Top-K(P_l U {tau*_local,l}) by confidence, for every task at once.

        Args:
          task_present: (n_tasks,) bool, whether task l elected a local expert this epoch.
          actions: (n_tasks, T_max, A) the elected local experts, gathered per task.
          lengths, conf: (n_tasks,) their valid lengths and confidences.
          epoch: scalar int, recorded in ``epoch_added``.
        On equal confidence the newer expert ranks first.
        """
        n_tasks, k = self.conf.shape
        new_ok = task_present & jnp.isfinite(conf)
        cand_actions = jnp.concatenate([actions[:, None].astype(self.actions.dtype), self.actions], axis=1)
        cand_length = jnp.concatenate([lengths[:, None].astype(jnp.int32), self.length], axis=1)
        cand_conf = jnp.concatenate([conf[:, None].astype(self.conf.dtype), self.conf], axis=1)
        cand_valid = jnp.concatenate([new_ok[:, None], self.valid], axis=1)
        cand_epoch = jnp.concatenate(
            [jnp.broadcast_to(jnp.asarray(epoch, jnp.int32), (n_tasks, 1)), self.epoch_added], axis=1
        )
        key = jnp.where(cand_valid, cand_conf, -jnp.inf)
        # lax.top_k keeps the lower index first on ties; the new candidate sits at index 0.
        _, order = jax.lax.top_k(key, k)
        take = lambda x: jnp.take_along_axis(x, order.reshape(order.shape + (1,) * (x.ndim - 2)), axis=1)  # noqa: E731
        kept_valid = take(cand_valid)
        return ExpertPool(
            actions=jnp.where(kept_valid[..., None, None], take(cand_actions), 0),
            length=jnp.where(kept_valid, take(cand_length), 0),
            conf=jnp.where(kept_valid, take(cand_conf), -jnp.inf),
            valid=kept_valid,
            epoch_added=jnp.where(kept_valid, take(cand_epoch), -1),
        )

    def stats(self) -> dict[str, Array]:
        """Per-task pool statistics over the valid entries: count, c_max, c_min, mean, std (population)."""
        return pool_statistics(self.conf, self.valid)


def pool_statistics(pool_conf: Array, pool_valid: Array) -> dict[str, Array]:
    """Count, max, min, mean and population std of confidence over the valid entries of the last axis.

    An empty pool gives count 0 and 0 for every statistic (finite, never NaN).
    """
    count = jnp.sum(pool_valid, axis=-1)
    any_valid = count > 0
    c_max = jnp.where(any_valid, jnp.max(jnp.where(pool_valid, pool_conf, -jnp.inf), axis=-1), 0.0)
    c_min = jnp.where(any_valid, jnp.min(jnp.where(pool_valid, pool_conf, jnp.inf), axis=-1), 0.0)
    safe = jnp.where(pool_valid, pool_conf, 0.0)
    mean = jnp.sum(safe, axis=-1) / jnp.maximum(count, 1)
    var = jnp.sum(jnp.where(pool_valid, jnp.square(pool_conf - mean[..., None]), 0.0), axis=-1) / jnp.maximum(count, 1)
    return {"count": count, "c_max": c_max, "c_min": c_min, "mean": mean, "std": jnp.sqrt(var)}
