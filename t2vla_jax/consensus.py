"""Group consensus: how typical a rollout is among the other rollouts of its group (same task, same
initial state), a self-reward candidate in the spirit of majority voting at test time. If a policy
succeeds in few ways that resemble each other and fails in many different ways, its successful rollouts
sit where the group is densest. Only what the policy produced or sensed enters (the end-effector path
from proprioception, the gripper command); never the environment's reward or success.

Rollouts are laid out group by group (``Trainer._start_states``: index = group * group_size + member).

The voters are either the group's other rollouts (``reward.consensus_reference: group``), which move with the
policy, or ``group_size`` rollouts of the frozen SFT policy from the same start states (``base``): a majority
the policy's drift cannot move. A reference record is laid out like the group's and holds no success at all.
"""

from __future__ import annotations

import jax.numpy as jnp

from t2vla_jax.dtw import minmax_normalize, pairwise_similarity


def end_points(feats, n_steps):
    """(N, F) the features at the last step of each rollout's horizon (``n_steps`` (N,), at least 1)."""
    idx = jnp.clip(n_steps - 1, 0, feats.shape[1] - 1)
    return jnp.take_along_axis(feats, idx[:, None, None], axis=1)[:, 0]


def group_members(x, group_size: int):
    """(N, K, ...) the K rollouts of each rollout's group (itself included)."""
    n = x.shape[0]
    return x.reshape((n // group_size, group_size) + x.shape[1:])[jnp.arange(n) // group_size]


def _others(valid, group_size: int):
    """(N, K) bool: the valid members of each rollout's group other than itself."""
    n = valid.shape[0]
    own = jnp.arange(n) % group_size
    return group_members(valid, group_size) & (jnp.arange(group_size)[None] != own[:, None])


def _voters(valid, group_size: int, ref_valid=None):
    """(N, K) bool: who votes on each rollout: its group's other valid rollouts, or (``ref_valid`` given) the
    valid reference rollouts of its group."""
    return _others(valid, group_size) if ref_valid is None else group_members(ref_valid, group_size)


def endpoint_consensus(points, valid, group_size: int, ref_points=None, ref_valid=None):
    """(mean_distance, density), each (N,), higher = more typical of the group.

    ``mean_distance`` is minus the mean Euclidean distance from a rollout's end point to the other valid
    rollouts' of its group; ``density`` the mean Gaussian kernel between them, with the group's median
    pairwise distance as bandwidth (so the scale is the group's own, and one far-off rollout does not set
    it). A group with fewer than two valid rollouts scores 0. With ``ref_points``/``ref_valid`` (a reference
    record laid out like ``points``) the voters are the group's reference rollouts instead.
    """
    others = _voters(valid, group_size, ref_valid)
    voters = points if ref_points is None else ref_points
    dist = jnp.linalg.norm(points[:, None] - group_members(voters, group_size), axis=-1)  # (N, K)
    count = jnp.maximum(others.sum(-1), 1)
    mean_distance = -jnp.where(others, dist, 0.0).sum(-1) / count
    # the group's bandwidth: median of its members' distances to the other members
    per_group = jnp.where(others, dist, jnp.nan).reshape(-1, group_size * group_size)
    h = jnp.nanmedian(per_group, axis=-1)
    h = jnp.where(jnp.isfinite(h) & (h > 0), h, 1.0)[jnp.arange(points.shape[0]) // group_size]
    kernel = jnp.exp(-0.5 * jnp.square(dist / h[:, None]))
    density = jnp.where(others, kernel, 0.0).sum(-1) / count
    alone = others.sum(-1) == 0
    return jnp.where(alone, 0.0, mean_distance), jnp.where(alone, 0.0, density)


def trajectory_consensus(feats, n_steps, valid, group_size: int, metric: str = "dtw", reference=None):
    """(N,) the mean similarity (Eq. 9's ``1 / (1 + D / max length)``) of a rollout's path over its
    horizon to the other valid rollouts' of its group; features min-max scaled over the batch first.
    ``reference`` = (feats, n_steps, valid) of a reference record: its group's rollouts vote instead (both
    records min-max scaled together)."""
    if reference is None:
        norm = minmax_normalize(feats, n_steps)
        voters, voter_steps = norm, n_steps
    else:
        ref_feats, ref_steps, _ = reference
        both = minmax_normalize(jnp.concatenate([feats, ref_feats]), jnp.concatenate([n_steps, ref_steps]))
        norm, voters, voter_steps = both[:feats.shape[0]], both[feats.shape[0]:], ref_steps
    sims = pairwise_similarity(norm, n_steps, group_members(voters, group_size), group_members(voter_steps, group_size),
                               metric=metric)
    others = _voters(valid, group_size, None if reference is None else reference[2])
    return jnp.where(others, sims, 0.0).sum(-1) / jnp.maximum(others.sum(-1), 1)


# The scores ``reward.mode: consensus`` can reward with (``reward.consensus``), all reported by diagnose.
CONSENSUS_SCORES = ("path_dtw", "endpoint_distance", "endpoint_density", "endpoint_gripper_density")


# Who votes (``reward.consensus_reference``): the group's other rollouts, or the frozen base's rollouts
CONSENSUS_REFERENCES = ("group", "base")


def consensus_reward(name: str, rec_ee, gripper, n_steps, valid, group_size: int, reference=None):
    """(N,) the consensus score ``name`` (``CONSENSUS_SCORES``) of each rollout, over ``n_steps``: the mean DTW
    similarity of its path (end-effector position and gripper command) to the group's others, or of where the
    path ends, its mean distance or kernel density (with the gripper's command at the scale of a few
    centimetres, so neither term swamps the other). ``reference``: a dict ``ee``, ``gripper``, ``n_steps``,
    ``valid`` of reference rollouts laid out like these (``consensus_reference: base``), who vote instead."""
    if name not in CONSENSUS_SCORES:
        raise ValueError(f"reward.consensus must be one of {list(CONSENSUS_SCORES)}, got {name!r}")
    ref = reference
    if name == "path_dtw":
        ref_path = None if ref is None else (jnp.concatenate([ref["ee"], ref["gripper"]], axis=-1), ref["n_steps"],
                                             ref["valid"])
        return trajectory_consensus(jnp.concatenate([rec_ee, gripper], axis=-1), n_steps, valid, group_size,
                                    reference=ref_path)

    def where_it_ends(ee, grip, steps):
        pos = end_points(ee, steps)
        if name == "endpoint_gripper_density":
            pos = jnp.concatenate([pos, 0.02 * end_points(grip, steps)], axis=-1)
        return pos

    ref_pos = None if ref is None else where_it_ends(ref["ee"], ref["gripper"], ref["n_steps"])
    mean_distance, density = endpoint_consensus(where_it_ends(rec_ee, gripper, n_steps), valid, group_size,
                                                ref_pos, None if ref is None else ref["valid"])
    return mean_distance if name == "endpoint_distance" else density


def consensus_columns(rec_ee, gripper, n_steps, valid, group_size: int) -> dict:
    """Every score of ``CONSENSUS_SCORES`` for one horizon, as diagnose reports them."""
    return {name: consensus_reward(name, rec_ee, gripper, n_steps, valid, group_size) for name in CONSENSUS_SCORES}
