"""Action normalisation with dataset statistics (OpenVLA's convention).

Policies live in a normalised space [-1, 1]^7: each continuous dimension is mapped by its dataset 1st and
99th percentiles (``low``, ``high``) to [-1, 1]; a dimension that never varies in the data (roll and pitch
here) is fixed at its value; the gripper is binary (-1 open, +1 closed) and passes through as its sign.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from flax import struct

GRIPPER_DIM = 6


@struct.dataclass
class ActionStats:
    low: jnp.ndarray  # (A,)
    high: jnp.ndarray  # (A,)
    varies: jnp.ndarray  # (A,) bool: False for constant dimensions and the (binary) gripper

    @classmethod
    def from_actions(cls, actions: np.ndarray, gripper_dim: int = GRIPPER_DIM) -> "ActionStats":
        """Statistics of (M, A) actions (valid steps only)."""
        actions = np.asarray(actions, np.float64)
        low = np.percentile(actions, 1, axis=0)
        high = np.percentile(actions, 99, axis=0)
        varies = (high - low) > 1e-6
        varies[gripper_dim] = False
        low[gripper_dim], high[gripper_dim] = -1.0, 1.0
        return cls(low=jnp.asarray(low, jnp.float32), high=jnp.asarray(high, jnp.float32), varies=jnp.asarray(varies))

    def same_layout(self, other: "ActionStats") -> bool:
        """Whether ``other`` has the same constant dimensions, which fix the scored tokens (``varies``):
        a program built for one serves the other's values."""
        return np.array_equal(np.asarray(self.varies), np.asarray(other.varies))

    def to_json(self) -> dict:
        return {"low": np.asarray(self.low).tolist(), "high": np.asarray(self.high).tolist(),
                "varies": np.asarray(self.varies).tolist(), "gripper_dim": GRIPPER_DIM}

    @classmethod
    def from_json(cls, d: dict) -> "ActionStats":
        return cls(low=jnp.asarray(d["low"], jnp.float32), high=jnp.asarray(d["high"], jnp.float32),
                   varies=jnp.asarray(d["varies"], bool))

    def normalize(self, a):
        """Environment action -> policy space [-1, 1]."""
        scaled = 2.0 * (a - self.low) / jnp.maximum(self.high - self.low, 1e-6) - 1.0
        out = jnp.where(self.varies, jnp.clip(scaled, -1.0, 1.0), 0.0)
        grip = jnp.where(a[..., GRIPPER_DIM] > 0, 1.0, -1.0)
        return out.at[..., GRIPPER_DIM].set(grip)

    def denormalize(self, a):
        """Policy space -> environment action (the gripper thresholded to +-1)."""
        scaled = (jnp.clip(a, -1.0, 1.0) + 1.0) / 2.0 * (self.high - self.low) + self.low
        out = jnp.where(self.varies, scaled, self.low)
        grip = jnp.where(a[..., GRIPPER_DIM] > 0, 1.0, -1.0)
        return out.at[..., GRIPPER_DIM].set(grip)


class StatsBound:
    """A jitted ``fn(x, stats, *rest)`` called as ``fn(x, *rest)`` with the statistics held here.

    The statistics are a traced argument of the compiled program, not constants baked into it, so one program
    serves any values of the same layout (``ActionStats.same_layout``): set ``stats`` and call again, nothing
    compiles. ``lower`` lowers with them, for compiling ahead of time.
    """

    def __init__(self, fn, stats: ActionStats):
        self._fn, self.stats = fn, stats

    def __call__(self, x, *rest, **kw):
        return self._fn(x, self.stats, *rest, **kw)

    def lower(self, x, *rest, **kw):
        return self._fn.lower(x, self.stats, *rest, **kw)
