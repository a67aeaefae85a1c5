"""The T²VLA epoch's variants and modes on tiny CPU shapes: the self-reward switches' no-leak test (with
executing half of each chunk), the oracle, one update's direction, the diagnosis probe. They build their own
trainers, so they live apart from test_pipeline.py (which shares one trainer across its tests) and run on
the other test worker; the tiny suite, demonstrations and base come from there.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import t2vla_jax  # noqa: F401
from t2vla_jax import ttrl
from t2vla_jax.config import load_config
from t2vla_jax.policies import make_policy
from test_pipeline import (STEPS, _leaves_equal, _obs_spec, assert_blind_to_success, base,  # noqa: F401
                           corrupt_success, data, env, tiny_overrides)


def phase_split(tr):
    """``tr``'s epoch in two compiled halves, so that one sampled record can be scored as it came and with its
    success corrupted: ``sample(state) -> record`` and ``learn(state, record) -> (state, metrics, extras)``
    (the effective horizons are computed in ``learn``, so a horizon that read success would show)."""
    sample = jax.jit(tr.sample_rollouts)
    learn = jax.jit(lambda state, rec: tr.epoch_from_rollouts(state, tr.with_horizons(rec)))
    return sample, learn


@pytest.mark.parametrize("kind", ["discrete", "flow"])
def test_no_reward_leak_in_the_self_reward_variants(env, base, kind):
    """Every self-reward switch that is not a default at once (the fixed horizon, log-probs at T = 1, DTW
    over the end-effector path, confidence scored by the frozen SFT policy; for the discrete policy the
    length-neutral advantage under the robot-stops horizon, the confidence of the first chunk only and
    executing half of each chunk, for the flow policy the fixed horizon, the policy-dependent ``draws``
    confidence and the consensus reward voted by the frozen base's rollouts (``reward.mode: consensus``,
    ``reward.consensus_reference: base``)): corrupting
    success changes nothing the epoch computes, the per-rollout record included. (``ttrl.horizon:
    first_success`` reads success by design and is left out: it is the paper-literal measurement.)

    Executing half of each chunk (``policy.execute: 4``, a base calibrated with ``--execute 4``): the trainer
    re-plans every 4 actions, so the 16-step rollouts take 4 policy calls; every recorded log-prob and KL is
    one of a call's executed tokens (of the acted dimensions), and the lengths come in whole calls of 4."""
    import dataclasses

    cfg, policy, params, stats = base
    # T = 1.6 so that log-probs at T = 1 differ from the sampling ones; one idle chunk ends a robot-stops
    # horizon, so that the fixed horizon differs from it
    extra = {"ttrl.horizon": "fixed", "reward.space": "ee", "ttrl.temperature": 1.6, "ttrl.idle_chunks": 1,
             "ttrl.confidence_policy": "reference"}
    if kind == "flow":
        # groups of 4: the consensus of a pair is symmetric (both get the same reward, so no advantage)
        extra.update({"policy.kind": "flow", "policy.flow_confidence": "draws", "policy.flow_confidence_draws": 2,
                      "reward.mode": "consensus", "reward.consensus_reference": "base", "ttrl.group_size": 4})
    else:  # the robot-stops horizon here, so that the length-neutral advantage sees lengths vary
        extra.update({"ttrl.confidence_temperature": "one", "ttrl.horizon": "robot_stop",
                      "reward.length_neutral": True, "ttrl.confidence_chunks": 1, "policy.execute": 4})
    cfg_v = load_config(None, tiny_overrides(**extra))
    pol = make_policy(cfg_v.policy)
    par = params if kind == "discrete" else pol.init(jax.random.PRNGKey(0), _obs_spec())
    if kind == "discrete":
        pol = dataclasses.replace(pol, execute=4)
    tr = ttrl.Trainer(cfg_v, env, pol, stats)
    state = tr.init_state(par, 0)
    if kind == "discrete":
        assert (tr.chunk, tr.n_chunks) == (4, 4)
        rec = jax.eval_shape(tr.rollout_phase, state)  # shapes only: `sample` below compiles the rollout
        scored = 4 * len(tr.policy.acted_dims)  # the 4 executed actions' tokens of the dimensions the env acts on
        assert rec["action"].shape == (4, 16, 7) and rec["log_prob"].shape == (4, 4, scored) and rec["kl"].shape == (4, 4)
    sample, learn = phase_split(tr)
    rec = sample(state)
    ref = learn(state, rec)
    assert bool(ref[1]["finite"]) and not _leaves_equal(ref[0].params, state.params)
    for corrupt in ("negate", "coin"):
        assert_blind_to_success(ref, learn(state, corrupt_success(rec, corrupt)))
    if kind == "flow":  # the consensus voters are the frozen base's rollouts, recorded without any success
        assert "success" not in rec["reference"]
        moved = sample(state.replace(params=jax.tree_util.tree_map(lambda x: 1.5 * x + 0.01, state.params)))
        assert not np.allclose(np.asarray(moved["ee"]), np.asarray(rec["ee"]))  # the policy's rollouts move
        np.testing.assert_allclose(np.asarray(moved["reference"]["ee"]), np.asarray(rec["reference"]["ee"]),
                                   rtol=1e-5, atol=1e-6)  # the base's do not
    # the fixed horizon counts every chunk (the tiny base rarely stops sooner, so the length-neutral
    # regression is traced here but its effect is tested in test_scoring); the end-effector pool stores 4
    # features a step
    lengths = np.asarray(ref[2]["rollouts"]["length"])
    assert kind == "discrete" or np.all(lengths == STEPS)
    assert kind == "flow" or (np.all(lengths % 4 == 0) and np.all(lengths <= 16))
    assert ref[0].pool.actions.shape[-1] == 4


def test_base_voters_sample_at_their_own_temperature(env, base):
    """``reward.consensus_voter_temperature``: the frozen base's voters sample at it, the group at
    ``ttrl.temperature``. Near 0 the 4 voters of a group, which start from one state, follow one path, while the
    group's rollouts at T = 1 still part; the voters' record still holds no success."""
    cfg, policy, params, stats = base
    cfg_v = load_config(None, tiny_overrides(**{"reward.mode": "consensus", "reward.consensus_reference": "base",
                                                "reward.consensus_voter_temperature": 1e-3, "ttrl.group_size": 4,
                                                "ttrl.temperature": 1.0}))
    tr = ttrl.Trainer(cfg_v, env, policy, stats)
    rec = jax.jit(tr.sample_rollouts)(tr.init_state(params, 0))
    assert "success" not in rec["reference"]

    def spread(ee):  # per group: the largest std over its rollouts of any step's end-effector coordinate
        ee = np.asarray(ee).reshape(tr.t.groups, tr.t.group_size, *ee.shape[1:])
        return ee.std(axis=1).reshape(tr.t.groups, -1).max(axis=1)

    voters, group = spread(rec["reference"]["ee"]), spread(rec["ee"])
    assert np.all(group > 1e-3), group  # T = 1: the group's rollouts part
    assert np.all(voters < 0.1 * group), (voters, group)  # T -> 0: the voters do not


def test_oracle_mode_reads_success(env, base):
    cfg, policy, params, stats = base
    # groups of 4: with a binary reward and no KL term, coin-flipped success must leave some group unequal
    cfg_o = load_config(None, tiny_overrides(**{"reward.mode": "env_success", "ttrl.group_size": 4}))
    tr = ttrl.Trainer(cfg_o, env, policy, stats)
    state = tr.init_state(params, 0)
    sample, learn = phase_split(tr)
    rec = sample(state)
    ref = learn(state, rec)
    for corrupt in ("negate", "coin"):
        assert not np.array_equal(np.asarray(learn(state, corrupt_success(rec, corrupt))[2]["reward"]),
                                  np.asarray(ref[2]["reward"]))
    # corrupted per step, success comes early in every rollout (a constant reward, no advantage); so the
    # advantage's dependence on success is shown with one success per group set by hand, on a record of
    # the same structure whose rollouts all run their full horizon (the compiled ``learn`` serves it)
    rec = jax.tree_util.tree_map(jnp.zeros_like, rec)
    rec.update(valid=jnp.ones_like(rec["valid"]), limit=jnp.full_like(rec["limit"], tr.n_chunks),
               group_ids=jnp.repeat(jnp.arange(tr.t.groups), tr.t.group_size),
               task_ids=jnp.repeat(jnp.arange(tr.t.groups) % env.n_tasks, tr.t.group_size))
    success = jnp.zeros_like(rec["success"]).at[::4, -1].set(True)  # at the last step: full horizons
    assert float(jnp.abs(learn(state, dict(rec, success=success))[2]["advantage"]).max()) > 0
    assert float(jnp.abs(learn(state, rec)[2]["advantage"]).max()) == 0


def test_one_update_moves_log_probs_with_the_advantage(env, base):
    """The sign of the whole update path (surrogate, optimiser): tokens of positive-advantage rollouts
    become more likely, those of negative ones less."""
    cfg0, policy, params, stats = base
    cfg = load_config(None, tiny_overrides(**{"ttrl.lr": 1e-3, "ttrl.entropy_coef": 0.0}))
    tr = ttrl.Trainer(cfg, env, policy, stats)
    policy = tr.policy  # as the trainer scores it (acted tokens, the gripper as its sign)
    state = tr.init_state(params, 0)
    n, c = 4, 2
    rng = np.random.default_rng(1)
    obs = {"image": jnp.asarray(rng.integers(0, 255, (n, c, 32, 32, 3)), jnp.uint8),
           "proprio": jnp.asarray(rng.normal(size=(n, c, 6)), jnp.float32),
           "instruction": jnp.ones((n, c, 20), jnp.int32)}
    flat = jax.tree_util.tree_map(lambda x: x.reshape((n * c,) + x.shape[2:]), obs)
    _, aux = policy.sample(params, flat, jax.random.PRNGKey(3), 1.6)
    aux_nc = jax.tree_util.tree_map(lambda x: x.reshape((n, c) + x.shape[1:]), aux)
    rec = {"obs": obs, "aux": aux_nc, "log_prob": aux_nc.log_prob}
    adv = jnp.array([1.0, -1.0, 1.0, -1.0])
    new_params, _, _ = tr.update_phase(state, rec, jnp.ones((n, c), bool), adv)
    delta = (policy.log_prob(new_params, flat, aux) - policy.log_prob(params, flat, aux)).reshape(n, -1).mean(1)
    delta = np.asarray(delta)
    assert delta[[0, 2]].mean() > 0 > delta[[1, 3]].mean(), delta


def test_diagnose_probe_scores_every_variant_without_reading_success(env, base):
    """The diagnosis batch: every variant's column is there, one value per rollout, and only the columns
    that read success by design (the outcome, the first-success horizon) change when success is corrupted."""
    from t2vla_jax import diagnose

    cfg, policy, params, stats = base
    cfg_d = load_config(None, tiny_overrides(**{"ttrl.group_size": 4, "ttrl.lr": 0, "ttrl.temperature": 1.6}))
    trainer, probe, empty_pools = diagnose.build_probe(cfg_d, env, policy, stats)
    state = trainer.init_state(params, 0)
    rec = jax.jit(trainer.sample_rollouts)(state)
    _, pools, ref = probe(state, empty_pools(), rec)
    n = trainer.n_rollouts
    names = set(ref)
    for tok in diagnose.DISCRETE_TOKENS:
        for temp in ("T", "T1"):
            for hor in ("robot_stop", "fixed", "first_success"):
                assert f"confidence/{tok}@{temp}/{hor}" in names
    assert {f"similarity/{v}" for v in diagnose.SIMILARITY_VARIANTS} <= names
    assert {f"consensus/endpoint_density/{h}" for h in diagnose.CONSENSUS_HORIZONS} <= names
    assert all(np.asarray(v).shape == (n,) for v in ref.values())
    # the variants are live: log-probs at T = 1 are not the ones at T = 1.6, the fixed horizon is the whole run
    assert not np.allclose(ref["confidence/acted_sign@T/fixed"], ref["confidence/acted_sign@T1/fixed"])
    assert np.all(np.asarray(ref["length/fixed"]) == STEPS)
    reads_success = {"success", "length/first_success"} | {k for k in names if k.endswith("/first_success")}
    for corrupt in ("negate", "coin"):
        out = probe(state, empty_pools(), corrupt_success(rec, corrupt))[2]
        for k in names - reads_success:
            np.testing.assert_array_equal(np.asarray(out[k]), np.asarray(ref[k]), err_msg=k)
    cols = {k: np.asarray(v) for k, v in ref.items()}
    cols["success"] = np.arange(n) % 4 == 0  # a hand-set outcome per group: every statistic is defined
    rep = diagnose.report(cols, n_boot=20)
    assert rep["confidence/acted_sign@T/first_success"]["leaks"] and not rep["confidence/trainer"]["leaks"]
    assert 0.0 <= rep["confidence/trainer"]["within_group_auroc"] <= 1.0
    best = diagnose.best_variant(rep, "confidence/")
    assert best is not None and not best.endswith("first_success")
