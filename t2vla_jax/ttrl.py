"""The T²VLA test-time RL epoch (Algorithm 1) as one jitted, pure function of the ``TrainState``.

    sample G groups (task, initial state) x N rollouts -> MJX rollout with action chunks (rollout.py)
    -> effective horizon (ttrl.horizon, robot-stops by default; the oracle uses first success)
    -> confidence (Eq. 3 / Eq. 5; ttrl.confidence_temperature, policy.flow_confidence)
    -> local experts, pool, DTW, hybrid reward, KL penalty, group advantages (scoring.py, Eqs. 6-13)
    -> clipped-surrogate updates (Eq. 14) with an entropy bonus, grad-norm clip, AdamW + schedule
    -> adaptive KL coefficient -> scalar metrics

The env's success enters only (a) the ``env_success`` oracle's reward and horizon, (b) the monitoring
metrics and the per-rollout record's success columns, and (c) ``ttrl.horizon: first_success``, the
paper-literal horizon kept to measure how much that setup leans on success (it leaks by design); the
``random`` control arm's reward is drawn independently of everything. The epoch is ``rollout_phase``
followed by ``epoch_from_rollouts``, so a test can corrupt success inside the env (a Brax ``Wrapper``) or in
the rollout record and check that nothing a self-reward mode computes changes.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax
from flax import struct
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from envs.tasks import state_offset
from t2vla_jax.actions import GRIPPER_DIM, StatsBound
from t2vla_jax.confidence import discrete_confidence, flow_confidence
from t2vla_jax.consensus import consensus_reward
from t2vla_jax.experts import ExpertPool
from t2vla_jax.grpo import AdaptiveKLController, clipped_surrogate
from t2vla_jax.policies.base import executed_actions
from t2vla_jax.rollout import (first_success_chunks, horizon_chunks, robot_stop_chunks, rollout,
                               success_within)
from t2vla_jax.scoring import ScoringConfig, score_rollouts

N_EVAL_INITS = 50


@struct.dataclass
class TrainState:
    params: dict
    ref_params: dict  # the frozen SFT policy (KL reference)
    opt_state: optax.OptState
    pool: ExpertPool
    kl: AdaptiveKLController
    rng: jax.Array
    epoch: jax.Array


def scoring_config(cfg) -> ScoringConfig:
    r = cfg.reward
    return ScoringConfig(mode=r.mode, fusion=r.fusion, similarity=r.similarity, normalization=r.normalization,
                         per_batch_advantage=r.per_batch_advantage, kl_reduce=r.kl_reduce,
                         pool_insert=r.pool_insert, length_neutral=r.length_neutral)


def make_optimizer(t, total_updates: int):
    """Grad-norm clip, then AdamW at ``t.lr`` under ``t.schedule``, after ``t.warmup_epochs`` of linear
    warmup from 0 (counted in optimizer steps: epochs x update_epochs x minibatches)."""
    warmup = t.warmup_epochs * t.update_epochs * t.minibatches
    if t.schedule == "cosine":
        lr = (optax.warmup_cosine_decay_schedule(0.0, t.lr, warmup, max(total_updates, warmup + 1)) if warmup
              else optax.cosine_decay_schedule(t.lr, max(total_updates, 1)))
    else:
        lr = optax.linear_schedule(0.0, t.lr, warmup) if warmup else t.lr
    return optax.chain(optax.clip_by_global_norm(t.grad_clip), optax.adamw(lr, weight_decay=t.weight_decay))


def batch_sharding(mesh: Mesh | None):
    return None if mesh is None else NamedSharding(mesh, PartitionSpec("batch"))


def default_mesh() -> Mesh:
    """All local (and, after ``jax.distributed.initialize``, global) devices on one ``batch`` axis."""
    import numpy as np

    return Mesh(np.asarray(jax.devices()), ("batch",))


def sanitize_rollouts(rec):
    """Rollouts whose simulation or policy produced a non-finite value (the suspected case: an MJX
    instability after an odd exploratory action, about once in a few thousand rollouts on the GPU) are
    marked invalid and their non-finite numbers replaced by zeros, so they take no part in the experts,
    the rewards, the advantages or the gradient (a NaN observation would otherwise reach the gradient
    through ``where``). Uses only what the simulator and the policy produced, never success."""
    def finite(x):
        x = jnp.asarray(x)
        if not jnp.issubdtype(x.dtype, jnp.floating):
            return jnp.ones(x.shape[:1], bool)
        return jnp.all(jnp.isfinite(x.reshape(x.shape[0], -1)), axis=1)

    keys = ("action", "log_prob", "kl", "motion", "ee")
    leaves = [rec[k] for k in keys if k in rec] + jax.tree_util.tree_leaves(rec.get("obs", {})) + \
        jax.tree_util.tree_leaves(rec.get("aux", {}))
    valid = jnp.all(jnp.stack([finite(x) for x in leaves]), axis=0)

    def clean(x):  # only the non-finite entries: zeroing whole rollouts would zero e.g. the temperature
        if not jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating):
            return x
        return jnp.where(jnp.isfinite(x), x, 0.0).astype(x.dtype)

    out = dict(rec)
    for k in keys:
        if k in out:
            out[k] = clean(out[k])
    for k in ("obs", "aux"):
        if k in out:
            out[k] = jax.tree_util.tree_map(clean, out[k])
    out["valid"] = valid
    return out


def confidence_window(chunk_mask, first_chunks: int):
    """The chunks a rollout's confidence averages: those of its effective horizon (``first_chunks`` 0), or
    only the first ``first_chunks`` of them."""
    if first_chunks <= 0:
        return chunk_mask
    return chunk_mask & (jnp.arange(chunk_mask.shape[-1]) < first_chunks)


def scored_policy(policy, stats, token_mask: str, gripper_sign: bool):
    """The policy as the trainer scores it. ``token_mask="acted"`` restricts log-probs, entropy, KL and so
    the confidence and the update to the action dimensions that reach the environment (those that vary in
    the data, and the gripper): the others are overwritten by ``ActionStats.denormalize``, so their tokens
    are pure sampling noise in the gradient. ``gripper_sign`` scores the discrete gripper token as the sign
    the environment reads."""
    import dataclasses

    import numpy as np

    if token_mask == "all" and not gripper_sign:
        return policy
    fields = {}
    if token_mask == "acted":
        acted = np.asarray(stats.varies).copy()
        acted[GRIPPER_DIM] = True
        fields["acted_dims"] = tuple(int(d) for d in np.flatnonzero(acted))
    if gripper_sign and hasattr(policy, "gripper_sign"):  # the flow policy scores Gaussian terms: no sign
        fields.update(gripper_sign=True, gripper_dim=GRIPPER_DIM)
    if not fields:
        return policy
    return dataclasses.replace(policy, **fields)


def epoch_keys(rng):
    """The epoch's keys, derived once from the state's: (next rng, start, rollout, update, scoring)."""
    return jax.random.split(rng, 5)


# What DTW compares (reward.space), and its feature width: the policy's normalised executed actions (the
# paper's), or the end-effector path (metres) with the gripper command, which ignores how an action was
# tokenised and what the controller did not follow.
SIMILARITY_SPACES = {"actions": 7, "ee": 4}
# The effective horizon T_i of a self-reward rollout (ttrl.horizon): the robot-stops rule, the task's full
# horizon, or the paper-literal cut at the first success, which READS THE ENV'S SUCCESS (a leak, for
# measuring how much the paper's setup leans on it; never a default, and outside the no-leak test).
HORIZONS = ("robot_stop", "fixed", "first_success")


def effective_chunks(rule, rec, chunk, limit, idle_chunks, idle_threshold):
    """(N,) chunks of each rollout that count, by ``rule`` (one of HORIZONS)."""
    if rule == "first_success":
        return first_success_chunks(rec["success"], chunk, limit)
    if rule == "fixed":
        return limit
    return robot_stop_chunks(rec["motion"], idle_chunks, idle_threshold, limit)


def similarity_features(rec, space):
    """(N, T, F) per-step features DTW compares (``SIMILARITY_SPACES``)."""
    if space == "ee":
        return jnp.concatenate([rec["ee"], rec["action"][..., GRIPPER_DIM:GRIPPER_DIM + 1]], axis=-1)
    return rec["action"]


def masked_pearson(x, y, mask):
    """Pearson r of x and y over ``mask`` (0 when either is constant there)."""
    m = mask.astype(jnp.float32)
    n = jnp.maximum(jnp.sum(m), 1.0)
    x, y = x.astype(jnp.float32), y.astype(jnp.float32)
    dx = (x - jnp.sum(m * x) / n) * m
    dy = (y - jnp.sum(m * y) / n) * m
    den = jnp.sqrt(jnp.sum(dx * dx) * jnp.sum(dy * dy))
    return jnp.where(den > 0, jnp.sum(dx * dy) / jnp.maximum(den, 1e-12), 0.0)


def within_group(x, group_ids, mask, n_groups):
    """x minus its group's mean over ``mask``: what is left once the (task, initial state) is known."""
    m = mask.astype(jnp.float32)
    x = x.astype(jnp.float32)
    mean = jax.ops.segment_sum(m * x, group_ids, n_groups) / jnp.maximum(jax.ops.segment_sum(m, group_ids, n_groups), 1)
    return x - mean[group_ids]


def flatten_chunks(tree):
    """(N, C, ...) per-chunk records -> (N * C, ...), the batch a policy call scores."""
    return jax.tree_util.tree_map(lambda x: x.reshape((-1,) + x.shape[2:]), tree)


def rescored_log_prob(policy, params, rec, at_one: bool = False):
    """(N, C, L) the recorded chunks' log-probs re-scored under ``params``, at the sampling temperature or
    (``at_one``) at T = 1."""
    n, c = rec["log_prob"].shape[:2]
    aux = flatten_chunks(rec["aux"])
    if at_one:
        aux = aux.replace(temperature=jnp.ones_like(aux.temperature))
    return policy.log_prob(params, flatten_chunks(rec["obs"]), aux).reshape(n, c, -1)


def flow_chunk_confidence(policy, params, rec, chunk, key):
    """(N, C, 1) the flow policy's policy-dependent density of each executed chunk (``policy.confidence``)."""
    n, c = rec["log_prob"].shape[:2]
    executed = rec["action"].reshape(n * c, chunk, -1)
    return policy.chunk_confidence(params, flatten_chunks(rec["obs"]), executed, key).reshape(n, c, 1)


def rollout_columns(rec, s, aux):
    """The per-rollout record of one epoch (``ttrl.record_rollouts``): one value (or one row per chunk) per
    rollout. ``success`` is the monitoring copy; nothing here feeds back into the reward."""
    chunk_mask = aux["chunk_mask"]
    per_chunk = jnp.mean(aux["terms"], axis=-1)
    return {
        "task": rec["task_ids"], "init": rec["init_ids"], "group": rec["group_ids"],
        "length": aux["lengths"], "valid": rec["valid"], "success": aux["outcome"],
        "success_in_horizon": aux["env_success"],
        "confidence": aux["conf"], "chunk_logp": jnp.where(chunk_mask, per_chunk, jnp.nan),
        "r_local": s.sim_local, "r_global": jnp.max(jnp.where(aux["pool_valid"], s.sim_pool, -jnp.inf), axis=-1),
        "w": s.fusion_w[rec["task_ids"]], "kl_penalty": s.kl_penalty, "reward": s.reward,
        "advantage": s.advantage,
    }


class Trainer:
    """Builds the epoch function for one (config, env, policy, action statistics)."""

    def __init__(self, cfg, env, policy, stats, mesh: Mesh | None = None):
        t = cfg.ttrl
        policy = scored_policy(policy, stats, t.token_mask, t.gripper_sign)
        self.cfg, self.env, self.policy, self.stats, self.mesh = cfg, env, policy, stats, mesh
        self.t = t
        self.chunk = executed_actions(policy)  # actions executed per policy call
        horizon = int(max(env.tasks.horizon))
        steps = horizon if cfg.env.max_steps is None else min(horizon, cfg.env.max_steps)
        self.n_chunks = (steps + self.chunk - 1) // self.chunk
        self.t_max = self.n_chunks * self.chunk
        self.n_rollouts = t.groups * t.group_size
        if mesh is not None and self.n_rollouts % mesh.size:
            raise ValueError(f"ttrl.groups * ttrl.group_size = {self.n_rollouts} must be divisible by the "
                             f"number of devices ({mesh.size})")
        self.scoring = scoring_config(cfg)
        self.oracle = cfg.reward.mode == "env_success"
        self.random_reward = cfg.reward.mode == "random"
        self.base_voters = cfg.reward.mode == "consensus" and cfg.reward.consensus_reference == "base"
        self.state_offset = state_offset(cfg.env.states)
        self.optimizer = make_optimizer(t, t.epochs * t.update_epochs * t.minibatches)
        # the action statistics are the compiled epoch's argument (actions.StatsBound): ``use_stats`` swaps
        # in other values of the same layout without compiling again
        self.epoch = StatsBound(jax.jit(lambda state, stats: self._epoch(state, stats)), stats)

    def use_stats(self, stats) -> None:
        """Run with ``stats`` from now on (the same constant dimensions as the trainer was built with, which
        fix the scored tokens)."""
        if not self.stats.same_layout(stats):
            raise ValueError(f"action statistics with constant dimensions {list(map(bool, stats.varies))} cannot "
                             f"replace {list(map(bool, self.stats.varies))}: build a new Trainer")
        self.stats = self.epoch.stats = stats

    # ---------------------------------------------------------------------------------------------
    def init_state(self, params, seed: int) -> TrainState:
        return TrainState(
            params=params, ref_params=jax.tree_util.tree_map(jnp.copy, params),
            opt_state=self.optimizer.init(params),
            pool=ExpertPool.empty(self.env.n_tasks, self.t.pool_size, self.t_max,
                                  SIMILARITY_SPACES[self.cfg.reward.space]),
            kl=AdaptiveKLController.create(self.t.kl_coef, self.t.kl_target, self.t.kl_horizon),
            rng=jax.random.PRNGKey(seed), epoch=jnp.int32(0))

    def _constrain(self, tree):
        sharding = batch_sharding(self.mesh)
        if sharding is None:
            return tree
        return jax.tree_util.tree_map(lambda x: jax.lax.with_sharding_constraint(x, sharding), tree)

    def _start_states(self, key):
        """G groups of (task, initial state), each repeated group_size times (identical starts in a group)."""
        t, env = self.t, self.env
        k_task, k_init, k_reset = jax.random.split(key, 3)
        offset = jax.random.randint(k_task, (), 0, env.n_tasks)
        group_task = (offset + jnp.arange(t.groups)) % env.n_tasks  # balanced over tasks
        if t.init_source == "eval":
            group_init = jax.random.randint(k_init, (t.groups,), 0, N_EVAL_INITS) + self.state_offset
        else:
            group_init = jnp.full((t.groups,), -1, jnp.int32)
        group_keys = jax.random.split(k_reset, t.groups)
        rep = lambda x: jnp.repeat(x, t.group_size, axis=0)  # noqa: E731
        task_ids, init_ids, keys = rep(group_task), rep(group_init), rep(group_keys)
        group_ids = rep(jnp.arange(t.groups))
        state = jax.vmap(self.env.reset_to)(keys, task_ids, init_ids)
        return self._constrain(state), task_ids, group_ids, init_ids

    def confidence_terms(self, params, rec, key, reference: bool = False):
        """(N, C, L) the per-token (discrete) or per-chunk (flow, L = 1) log-likelihoods confidence averages:
        the recorded ones (at the sampling temperature; Eq. 4 for the flow), re-scored at T = 1
        (``ttrl.confidence_temperature: one``), or the flow's policy-dependent chunk density
        (``policy.flow_confidence``: mode / draws). ``reference``: ``params`` are not the ones that sampled
        (``ttrl.confidence_policy: reference``), so the recorded log-probs are re-scored under them."""
        if self.cfg.policy.kind != "discrete":
            if self.policy.confidence == "sde":
                return rec["log_prob"]
            return flow_chunk_confidence(self.policy, params, rec, self.chunk, key)
        at_one = self.t.confidence_temperature == "one"
        if not (at_one or reference):
            return rec["log_prob"]
        return rescored_log_prob(self.policy, params, rec, at_one=at_one)

    def confidence_params(self, state: TrainState):
        """The parameters that score confidence (``ttrl.confidence_policy``) and whether they are the frozen
        reference."""
        if self.t.confidence_policy == "reference":
            return state.ref_params, True
        return state.params, False

    def confidence(self, terms, chunk_mask):
        """(N,) Eq. 3 (discrete) or Eq. 5 (flow) over the chunks in ``chunk_mask``."""
        if self.cfg.policy.kind == "discrete":
            return jax.vmap(discrete_confidence)(terms, chunk_mask)
        return jax.vmap(flow_confidence)(terms[..., 0], chunk_mask)

    def _update(self, state: TrainState, rec, chunk_mask, advantages, key):
        """PPO-style passes over the batch: ``update_epochs`` x ``minibatches`` clipped-surrogate steps."""
        t, policy = self.t, self.policy
        n, c = chunk_mask.shape
        mb = n // t.minibatches
        flat = lambda x: x.reshape((-1,) + x.shape[2:])  # noqa: E731  (N, C, ...) -> (N * C, ...)

        def loss_fn(params, idx):
            take = lambda x: flat(x[idx])  # noqa: E731
            obs = jax.tree_util.tree_map(take, rec["obs"])
            aux = jax.tree_util.tree_map(take, rec["aux"])
            logp = policy.log_prob(params, obs, aux).reshape(mb, -1)  # (mb, C * L)
            n_tok = logp.shape[1] // c
            logp_old = rec["log_prob"][idx].reshape(mb, -1)
            mask = jnp.repeat(chunk_mask[idx], n_tok, axis=1)
            pg, diag = clipped_surrogate(logp, logp_old, advantages[idx], mask, t.clip_low, t.clip_high,
                                         loss_agg=t.loss_agg)
            ent = policy.entropy(params, obs, aux).reshape(mb, -1)
            entropy = jnp.sum(jnp.where(mask, ent, 0.0)) / jnp.maximum(jnp.sum(mask), 1)
            loss, extra = pg - t.entropy_coef * entropy, {}
            if t.kl_loss_coef > 0:  # a static switch: the default program has no second forward pass
                kl_tok = policy.kl(params, state.ref_params, obs, aux).reshape(mb, -1)
                kl_mask = jnp.repeat(chunk_mask[idx], kl_tok.shape[1] // c, axis=1)
                kl_loss = jnp.sum(jnp.where(kl_mask, kl_tok, 0.0)) / jnp.maximum(jnp.sum(kl_mask), 1)
                loss, extra = loss + t.kl_loss_coef * kl_loss, {"kl_loss": kl_loss}
            return loss, {"pg_loss": pg, "entropy": entropy, **extra, **diag}

        def step(carry, idx):
            params, opt_state, stopped = carry
            (loss, diag), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, idx)
            updates, new_opt_state = self.optimizer.update(grads, opt_state, params)
            new_params = optax.apply_updates(params, updates)
            extra = {}
            if t.early_stop_kl > 0:  # a static switch: the default program has no early stop
                stopped = stopped | (diag["approx_kl"] > 1.5 * t.early_stop_kl)
                keep = lambda new, old: jax.tree_util.tree_map(  # noqa: E731
                    lambda a, b: jnp.where(stopped, b, a), new, old)
                new_params, new_opt_state = keep(new_params, params), keep(new_opt_state, opt_state)
                extra = {"update_steps_taken": 1.0 - stopped.astype(jnp.float32)}
            out = {"loss": loss, "grad_norm": optax.global_norm(grads), **diag, **extra}
            return (new_params, new_opt_state, stopped), out

        perms = jax.vmap(lambda k: jax.random.permutation(k, n))(jax.random.split(key, t.update_epochs))
        batches = perms.reshape(t.update_epochs * t.minibatches, mb)
        init = (state.params, state.opt_state, jnp.zeros((), bool))
        (params, opt_state, _), diags = jax.lax.scan(step, init, batches)
        return params, opt_state, jax.tree_util.tree_map(jnp.mean, diags)

    def rollout_phase(self, state: TrainState, stats=None):
        """Phase 1: sample the groups and roll them out (``sample_rollouts``); the effective horizons
        (``with_horizons``)."""
        return self.with_horizons(self.sample_rollouts(state, stats))

    def sample_rollouts(self, state: TrainState, stats=None):
        """The groups' rollouts as recorded, with each task's horizon in chunks (``limit``); with
        ``reward.consensus_reference: base`` also the frozen SFT policy's rollouts from the same start states
        (``reference``: end-effector path, gripper command, motion and validity, no success)."""
        _, k_start, k_roll, _, _ = epoch_keys(state.rng)
        start, task_ids, group_ids, init_ids = self._start_states(k_start)
        stats = self.stats if stats is None else stats

        def roll(params, key, temperature=self.t.temperature):
            return rollout(self.env, self.policy, params, stats, start, key, n_chunks=self.n_chunks,
                           temperature=temperature, ref_params=state.ref_params)[1]

        reference = None
        if self.base_voters:
            # both policies in one vmapped rollout: one compiled scan and one batch of 2N on the device; the
            # voters may sample at their own temperature (reward.consensus_voter_temperature)
            voter_t = self.cfg.reward.consensus_voter_temperature
            temps = jnp.array([self.t.temperature, self.t.temperature if voter_t is None else voter_t])
            both = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), state.params, state.ref_params)
            recs = jax.vmap(roll)(both, jnp.stack([k_roll, jax.random.fold_in(k_roll, 1)]), temps)
            rec = jax.tree_util.tree_map(lambda x: x[0], recs)
            base = sanitize_rollouts(jax.tree_util.tree_map(lambda x: x[1], recs))
            reference = {"ee": base["ee"], "gripper": base["action"][..., GRIPPER_DIM:GRIPPER_DIM + 1],
                         "motion": base["motion"], "valid": base["valid"]}
        else:
            rec = roll(state.params, k_roll)
        rec = sanitize_rollouts(rec)
        limit = horizon_chunks(start.info["horizon"], self.chunk, self.n_chunks)
        rec.update(task_ids=task_ids, group_ids=group_ids, init_ids=init_ids, limit=limit)
        if reference is not None:
            rec["reference"] = reference
        return rec

    def with_horizons(self, rec):
        """``rec`` with each rollout's effective horizon in chunks (``n_valid``): success's first step for
        the oracle, ``ttrl.horizon`` otherwise (also for the reference rollouts, whose ``n_steps`` it adds)."""
        t = self.t
        n_valid = effective_chunks("first_success" if self.oracle else t.horizon, rec, self.chunk, rec["limit"],
                                   t.idle_chunks, t.idle_threshold)
        out = {**rec, "n_valid": n_valid}
        if "reference" in rec:  # config.validate keeps ttrl.horizon off first_success here: no success to read
            ref = rec["reference"]
            ref_chunks = effective_chunks(t.horizon, ref, self.chunk, rec["limit"], t.idle_chunks, t.idle_threshold)
            out["reference"] = {**ref, "n_steps": ref_chunks * self.chunk}
        return out

    def scoring_phase(self, state: TrainState, rec):
        """Phases 2-4 up to the advantage: confidence, experts, pool, DTW, reward, advantages."""
        chunk = self.chunk
        lengths = rec["n_valid"] * chunk
        chunk_mask = (jnp.arange(self.n_chunks)[None] < rec["n_valid"][:, None]) & rec["valid"][:, None]
        env_success = success_within(rec["success"], lengths) & rec["valid"]
        outcome = success_within(rec["success"], rec["limit"] * chunk) & rec["valid"]  # over the task's horizon
        scorer, reference = self.confidence_params(state)
        terms = self.confidence_terms(scorer, rec, jax.random.fold_in(epoch_keys(state.rng)[4], 2), reference)
        conf = self.confidence(terms, confidence_window(chunk_mask, self.t.confidence_chunks))
        kl_steps = jnp.zeros(rec["action"].shape[:2]).at[:, ::chunk].set(rec["kl"])  # a chunk's KL at its 1st step
        random_reward = None
        if self.random_reward:  # the control arm: independent of the rollouts and of everything the env says
            key = jax.random.fold_in(epoch_keys(state.rng)[4], 1)
            random_reward = jax.random.bernoulli(key, self.cfg.reward.random_p, lengths.shape).astype(jnp.float32)
        consensus = None
        if self.cfg.reward.mode == "consensus":  # the rollouts' agreement within their group, over the horizon
            consensus = consensus_reward(self.cfg.reward.consensus, rec["ee"],
                                         rec["action"][..., GRIPPER_DIM:GRIPPER_DIM + 1], lengths, rec["valid"],
                                         self.t.group_size, reference=rec.get("reference"))
        pool, s = score_rollouts(self.scoring, state.pool, similarity_features(rec, self.cfg.reward.space),
                                 lengths, conf, rec["task_ids"],
                                 rec["group_ids"], kl_steps, state.kl.value, state.epoch, n_groups=self.t.groups,
                                 valid=rec["valid"], env_success=env_success if self.oracle else None,
                                 random_reward=random_reward, consensus=consensus)
        return pool, s, {"lengths": lengths, "chunk_mask": chunk_mask, "env_success": env_success, "conf": conf,
                         "outcome": outcome, "terms": terms, "pool_valid": pool.valid[rec["task_ids"]]}

    def update_phase(self, state: TrainState, rec, chunk_mask, advantages):
        k_upd = epoch_keys(state.rng)[3]
        return self._update(state, rec, chunk_mask, advantages, k_upd)

    def _epoch(self, state: TrainState, stats=None):
        return self.epoch_from_rollouts(state, self.rollout_phase(state, stats))

    def epoch_from_rollouts(self, state: TrainState, rec):
        """Phases 2-5 on a rollout record (``rollout_phase``'s): scoring, the update, the next state, metrics
        and extras. The env's success in ``rec`` reaches only the oracle's reward and the monitoring."""
        t = self.t
        pool, s, aux = self.scoring_phase(state, rec)
        lengths, chunk_mask, env_success, conf = aux["lengths"], aux["chunk_mask"], aux["env_success"], aux["conf"]
        params, opt_state, diag = self.update_phase(state, rec, chunk_mask, s.advantage)
        rng = epoch_keys(state.rng)[0]
        task_ids = rec["task_ids"]
        n_tok = rec["log_prob"].shape[-1]
        kl_token = jnp.sum(jnp.where(chunk_mask, rec["kl"], 0.0)) / jnp.maximum(jnp.sum(chunk_mask) * n_tok, 1)
        kl = state.kl.update(kl_token, self.n_rollouts) if t.adaptive_kl else state.kl
        present = s.expert_present
        expert_success = env_success[s.expert_index]
        metrics = {
            "train_success": jnp.mean(env_success), "reward": jnp.mean(s.reward),
            "reward_sim": jnp.mean(s.reward_sim), "reward_std": jnp.std(s.reward),
            "confidence": jnp.mean(conf), "kl": kl_token, "kl_coef": state.kl.value,
            "w": jnp.sum(jnp.where(present, s.fusion_w, 0.0)) / jnp.maximum(jnp.sum(present), 1),
            "sim_local": jnp.mean(s.sim_local), "length": jnp.mean(lengths.astype(jnp.float32)),
            "expert_success": jnp.sum(jnp.where(present, expert_success, 0.0)) / jnp.maximum(jnp.sum(present), 1),
            "pool_fill": jnp.mean(pool.valid.astype(jnp.float32)),
            "advantage_abs": jnp.mean(jnp.abs(s.advantage)), **diag,
            # groups whose rollouts got different rewards: only those move the policy (GRPO's zero-variance
            # groups have advantage 0)
            "active_groups": jnp.mean(jax.ops.segment_max(jnp.abs(s.advantage), rec["group_ids"],
                                                          num_segments=t.groups) > 0),
            "success_advantage": jnp.sum(jnp.where(env_success, s.advantage, 0.0)) / jnp.maximum(jnp.sum(env_success), 1),
            "invalid_rollouts": jnp.sum(~rec["valid"]).astype(jnp.float32),
            # monitoring of the paper's claim that confidence tracks success better as training goes on
            "conf_success_r": masked_pearson(conf, aux["outcome"], rec["valid"]),
            "conf_success_r_within": masked_pearson(*(within_group(x, rec["group_ids"], rec["valid"], t.groups)
                                                      for x in (conf, aux["outcome"])), rec["valid"]),
            # how much of the update points where the oracle's would: 1 under the oracle, 0 for the random
            # control (GRPO's advantage is already centred within its group)
            "advantage_success_r_within": masked_pearson(
                s.advantage, within_group(aux["outcome"], rec["group_ids"], rec["valid"], t.groups), rec["valid"]),
        }
        finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in
                                    (s.reward, s.advantage, diag["loss"], diag["grad_norm"])]))
        finite = finite & jnp.any(rec["valid"])
        metrics["finite"] = finite
        new = TrainState(params=params, ref_params=state.ref_params, opt_state=opt_state, pool=pool, kl=kl,
                         rng=rng, epoch=state.epoch + 1)
        extras = {"confidence": conf, "success": env_success, "task_id": task_ids, "length": lengths,
                  "expert_index": s.expert_index, "expert_present": present, "actions": rec["action"],
                  "reward": s.reward, "advantage": s.advantage,
                  "rollouts": rollout_columns(rec, s, aux)}
        return new, metrics, extras
