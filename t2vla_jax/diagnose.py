"""Does the self-reward carry signal on a policy? ``python -m t2vla_jax.diagnose``

From a base (``ttrl.base``) or a run folder's last checkpoint (``--run``), with the policy held fixed
(lr = 0: the expert pool fills as in training, the parameters never change), it rolls out ``--batches``
batches of ``ttrl.groups`` x ``ttrl.group_size`` rollouts on the **selection** states (``env.states``) at
each ``--temperatures`` value and scores every rollout by every variant of

  confidence   the scored tokens (all / acted dimensions / acted with the gripper as its sign), the
               temperature of the log-probs (the sampling one / T = 1), the effective horizon (robot-stops
               / the task's fixed horizon / first success, which LEAKS and is there only to measure how
               much the paper's setup leans on it); for flow policies Eq. 4 (``sde``) against the
               policy-dependent ``mode`` and ``draws`` chunk densities;
  similarity   the hybrid reward (Eq. 10) with DTW or Euclidean over the actions, per-task or fixed
               normalisation, and DTW over the end-effector path; its local and global terms;
  consensus    how typical a rollout is of its group (``t2vla_jax.consensus``): its end point's mean
               distance and kernel density among the group's other end points (with and without the
               gripper's command), and its path's mean DTW similarity to theirs;
  advantage    the trainer's own (the config's reward settings),

and reports, per variant, the within-group AUROC against success and the top-1 lift with bootstrap CIs,
pooled and decile r, per task, and the partial r given the effective length (``signal_stats``). Success
(over the task's whole horizon) is read only to report. Writes ``diagnose.json``, ``diagnose.png`` and
the per-rollout scores (``rollouts_T<temperature>.npz``) to ``--out``.

    python -m t2vla_jax.diagnose ttrl.base=bases/spatial_discrete_1shot env.suite=spatial policy.size=small
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

import numpy as np

# Similarity variants: name -> (reward.space, reward.similarity, reward.normalization)
SIMILARITY_VARIANTS = {
    "dtw_actions_per_task": ("actions", "dtw", "per_task"),  # the paper's
    "dtw_actions_fixed": ("actions", "dtw", "fixed"),
    "euclidean_actions_per_task": ("actions", "euclidean", "per_task"),
    "dtw_ee_per_task": ("ee", "dtw", "per_task"),
}
DISCRETE_TOKENS = {"all": ("all", False), "acted": ("acted", False), "acted_sign": ("acted", True)}
FLOW_CONFIDENCES_SCORED = ("sde", "mode", "draws")
CONSENSUS_HORIZONS = ("robot_stop", "fixed")  # group consensus is scored over these (never first success)
LEAKING = ("first_success",)  # horizon rules that read success: reported, never eligible as the best


def _say(msg):
    print(msg, flush=True)


def build_probe(cfg, env, raw_policy, stats):
    """(trainer, probe, empty_pools): ``probe(state, pools) -> (state, pools, columns)`` runs one batch at
    lr = 0 and returns every variant's per-rollout score (jitted once). ``probe(state, pools, rollouts)``
    scores a given record of ``trainer.sample_rollouts`` instead of sampling one (the no-leak test corrupts
    its success)."""
    import jax
    import jax.numpy as jnp

    from t2vla_jax import ttrl
    from t2vla_jax.actions import GRIPPER_DIM
    from t2vla_jax.consensus import consensus_columns
    from t2vla_jax.experts import ExpertPool
    from t2vla_jax.scoring import score_rollouts

    trainer = ttrl.Trainer(cfg, env, raw_policy, stats)
    t, chunk = cfg.ttrl, trainer.chunk
    discrete = cfg.policy.kind == "discrete"
    if discrete:
        scorers = {name: ttrl.scored_policy(raw_policy, stats, mask, sign)
                   for name, (mask, sign) in DISCRETE_TOKENS.items()}
    else:
        scorers = {name: dataclasses.replace(trainer.policy, confidence=name) for name in FLOW_CONFIDENCES_SCORED}

    def empty_pools():
        return {name: ExpertPool.empty(env.n_tasks, t.pool_size, trainer.t_max, ttrl.SIMILARITY_SPACES[space])
                for name, (space, _, _) in SIMILARITY_VARIANTS.items()}

    def probe(state, pools, rollouts=None):
        rec = trainer.with_horizons(trainer.sample_rollouts(state) if rollouts is None else rollouts)
        pool, s, aux = trainer.scoring_phase(state, rec)
        limit, valid = rec["limit"], rec["valid"]
        horizons = {h: ttrl.effective_chunks(h, rec, chunk, limit, t.idle_chunks, t.idle_threshold)
                    for h in ttrl.HORIZONS}
        n, c = rec["log_prob"].shape[:2]
        terms = {}
        if discrete:
            obs, sample_aux = ttrl.flatten_chunks(rec["obs"]), ttrl.flatten_chunks(rec["aux"])
            for name, pol in scorers.items():
                terms[f"{name}@T"] = pol.log_prob(state.params, obs, sample_aux).reshape(n, c, -1)
                terms[f"{name}@T1"] = ttrl.rescored_log_prob(pol, state.params, rec, at_one=True)
        else:
            key = jax.random.fold_in(state.rng, 7)
            terms["sde"] = rec["log_prob"]
            for name in ("mode", "draws"):
                terms[name] = ttrl.flow_chunk_confidence(scorers[name], state.params, rec, chunk, key)
        cols = {"task": rec["task_ids"], "init": rec["init_ids"], "group": rec["group_ids"],
                "valid": valid, "success": aux["outcome"], "length": aux["lengths"]}
        for hname, n_valid in horizons.items():
            mask = (jnp.arange(c)[None] < n_valid[:, None]) & valid[:, None]
            cols[f"length/{hname}"] = n_valid * chunk
            for tname, x in terms.items():
                cols[f"confidence/{tname}/{hname}"] = trainer.confidence(x, mask)
        # group consensus (t2vla_jax.consensus) over the horizons that do not read success
        grip = rec["action"][..., GRIPPER_DIM:GRIPPER_DIM + 1]
        for hname in CONSENSUS_HORIZONS:
            steps = jnp.minimum(horizons[hname] * chunk, rec["ee"].shape[1])
            for cname, v in consensus_columns(rec["ee"], grip, steps, valid, t.group_size).items():
                cols[f"consensus/{cname}/{hname}"] = v
        # the similarity variants, each with its own pool; experts elected by the trainer's confidence
        new_pools = {}
        for name, (space, sim, norm) in SIMILARITY_VARIANTS.items():
            scfg = dataclasses.replace(trainer.scoring, mode="t2vla", similarity=sim, normalization=norm)
            feats = ttrl.similarity_features(rec, space)
            new_pools[name], sv = score_rollouts(scfg, pools[name], feats, aux["lengths"], aux["conf"],
                                                 rec["task_ids"], rec["group_ids"], jnp.zeros(feats.shape[:2]), 0.0,
                                                 state.epoch, n_groups=t.groups, valid=valid)
            cols[f"similarity/{name}"] = sv.reward_sim
            cols[f"similarity_local/{name}"] = sv.sim_local
            cols[f"similarity_global/{name}"] = jnp.max(
                jnp.where(new_pools[name].valid[rec["task_ids"]], sv.sim_pool, -jnp.inf), axis=-1)
        cols["advantage/trainer"] = s.advantage
        cols["confidence/trainer"] = aux["conf"]
        nxt = state.replace(rng=ttrl.epoch_keys(state.rng)[0], pool=pool, epoch=state.epoch + 1)
        return nxt, new_pools, cols

    return trainer, jax.jit(probe), empty_pools


def collect(cfg, env, policy, stats, params, batches: int, seed: int):
    """Per-rollout columns (numpy) of ``batches`` batches at the config's temperature."""
    import jax

    trainer, probe, empty_pools = build_probe(cfg, env, policy, stats)
    state = trainer.init_state(params, seed)
    pools = empty_pools()
    out = []
    for b in range(batches):
        t0 = time.time()
        state, pools, cols = probe(state, pools)
        cols = {k: np.asarray(v) for k, v in jax.device_get(cols).items()}
        cols["group"] = cols["group"] + b * cfg.ttrl.groups  # groups of different batches are different
        cols["batch"] = np.full(cols["task"].shape, b)
        out.append(cols)
        _say(f"[diagnose] T = {cfg.ttrl.temperature:g}: batch {b + 1}/{batches} ({len(cols['task'])} rollouts, "
             f"success {cols['success'].mean():.2f}) in {time.time() - t0:.0f} s")
    return {k: np.concatenate([c[k] for c in out]) for k in out[0]}


def report(cols: dict, n_boot: int = 1000, seed: int = 0) -> dict:
    """``signal_stats.signal_report`` of every score column over the valid rollouts."""
    from t2vla_jax import signal_stats

    ok = cols["valid"].astype(bool)
    success, group, task = cols["success"][ok], cols["group"][ok], cols["task"][ok]
    out = {}
    for name, score in cols.items():
        if "/" not in name or name.startswith("length/"):
            continue
        # the partial r is taken given the variant's own effective length (the trainer's for the rest)
        rule = name.rsplit("/", 1)[-1]
        length = cols.get(f"length/{rule}", cols["length"])[ok]
        out[name] = signal_stats.signal_report(score[ok], success, group, length=length, task=task,
                                               n_boot=n_boot, seed=seed)
        out[name]["leaks"] = any(name.endswith("/" + h) for h in LEAKING)
        out[name]["carries_signal"] = signal_stats.carries_signal(out[name])
    return out


def figure(results: dict, path: str, title: str) -> None:
    """AUROC and top-1 lift with their CIs per variant (one row per temperature), go/no-go lines."""
    from t2vla_jax.plots import subplots

    temps = list(results)
    names = list(results[temps[0]])
    fig, axes = subplots(len(temps), 2, figsize=(14, 0.28 * len(names) + 1.5), squeeze=False)
    for row, temp in enumerate(temps):
        rep = results[temp]
        y = np.arange(len(names))
        for col, (key, line, label) in enumerate((("within_group_auroc", 0.65, "within-group AUROC"),
                                                  ("top1_lift", 0.10, "top-1 lift (success points / 100)"))):
            ax = axes[row, col]
            v = np.array([rep[n][key] for n in names])
            ci = np.array([rep[n][key + "_ci95"] for n in names])
            colors = ["tab:red" if rep[n]["leaks"] else "tab:blue" for n in names]
            ax.barh(y, v, color=colors, alpha=0.7)
            ax.errorbar(v, y, xerr=np.abs(ci.T - v), fmt="none", ecolor="k", lw=0.8)
            ax.axvline(line, color="g", ls="--", lw=1)
            ax.axvline(0.5 if col == 0 else 0.0, color="gray", lw=0.8)
            ax.set_yticks(y)
            ax.set_yticklabels(names if col == 0 else [], fontsize=7)
            ax.set_title(f"{label}, T = {temp}", fontsize=9)
    fig.suptitle(title + "  (red: reads success, not a candidate; green: go/no-go line)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def best_variant(rep: dict, prefix: str) -> str | None:
    """The non-leaking variant of ``prefix`` with the highest within-group AUROC (ties: larger lift); the
    ``*/trainer`` columns repeat the config's own variant and are not candidates."""
    cands = [k for k in rep if k.startswith(prefix) and not k.endswith("/trainer") and not rep[k]["leaks"]
             and np.isfinite(rep[k]["within_group_auroc"])]
    return max(cands, key=lambda k: (rep[k]["within_group_auroc"], rep[k]["top1_lift"]), default=None)


def _load_params(cfg, args, env, policy):
    """(params, stats, what) from ``--run`` (its last checkpoint) or the config's base."""
    from t2vla_jax import bases

    params, stats, _ = bases.load(cfg, policy)
    if not args.run:
        return params, stats, cfg.base_dir
    from t2vla_jax import ttrl
    from t2vla_jax.checkpoint import TrainCheckpoints

    trainer = ttrl.Trainer(cfg, env, policy, stats)
    ck = TrainCheckpoints(os.path.join(args.run, "checkpoints"))
    if ck.latest() is None:
        raise FileNotFoundError(f"no checkpoint in {os.path.join(args.run, 'checkpoints')}")
    state, _ = ck.restore(trainer.init_state(params, 0))
    return state.params, stats, f"{args.run} (epoch {ck.latest()})"


def main(argv=None) -> int:
    from t2vla_jax.config import ConfigError, load_config
    from t2vla_jax.policies import make_policy
    from t2vla_jax.reward import CONTROL_MODES, SELF_REWARD_MODES
    from t2vla_jax import bases
    from t2vla_jax.stages import make_env
    from t2vla_jax.train import _compilation_cache

    p = argparse.ArgumentParser(prog="python -m t2vla_jax.diagnose", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", default=None, help="YAML config (default: the built-in defaults)")
    p.add_argument("--run", default=None, help="a ttrl run folder: its config.yaml and last checkpoint")
    p.add_argument("--batches", type=int, default=4, help="batches of ttrl.groups x ttrl.group_size (default 4)")
    p.add_argument("--temperatures", default=None,
                   help="comma-separated sampling temperatures (discrete; default: ttrl.temperature)")
    p.add_argument("--out", default=None, help="output folder (default: <run_dir>/diagnose)")
    p.add_argument("--boot", type=int, default=1000, help="bootstrap resamples for the CIs")
    p.add_argument("--report-only", action="store_true",
                   help="recompute diagnose.json and the figure from the rollouts_T*.npz already in --out")
    p.add_argument("overrides", nargs="*", help="key.sub=value config overrides")
    args = p.parse_args(argv)
    if args.batches < 1:
        print("error: --batches must be >= 1", file=sys.stderr)
        return 2
    config = args.config or (os.path.join(args.run, "config.yaml") if args.run else None)
    try:
        cfg = load_config(config, ["stage=ttrl", "env.states=selection", "ttrl.lr=0", *args.overrides])
        temps = [float(x) for x in args.temperatures.split(",")] if args.temperatures else [cfg.ttrl.temperature]
        if any(x <= 0 for x in temps):
            raise ConfigError(f"--temperatures must all be > 0, got {temps}")
        if cfg.reward.mode in CONTROL_MODES or cfg.ttrl.horizon == "first_success":
            raise ConfigError("diagnose measures the self-reward: reward.mode must be one of "
                              f"{list(SELF_REWARD_MODES)} (got {cfg.reward.mode!r}) and ttrl.horizon not "
                              f"first_success (got {cfg.ttrl.horizon!r}); the first-success horizon is scored "
                              "as a variant anyway")
        if cfg.policy.kind == "flow" and len(temps) > 1:
            raise ConfigError("--temperatures: flow policies sample with policy.noise_level; give one value")
    except (ConfigError, ValueError) as e:
        print(f"config error: {e}", file=sys.stderr)
        return 2
    if cfg.env.states != "selection":
        _say(f"[diagnose] WARNING: env.states={cfg.env.states}: choices belong on the selection states")
    try:
        cfg = bases.with_base_rules(cfg)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out_dir = args.out or os.path.join(cfg.run_dir, "diagnose")
    os.makedirs(out_dir, exist_ok=True)
    if args.report_only:
        what = cfg.base_dir if not args.run else args.run
    else:
        _compilation_cache()
        env = make_env(cfg)
        policy = make_policy(cfg.policy)
        try:
            params, stats, what = _load_params(cfg, args, env, policy)
        except (FileNotFoundError, ValueError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
    results, meta = {}, {}
    for temp in temps:
        cfg.ttrl.temperature = temp
        npz = os.path.join(out_dir, f"rollouts_T{temp:g}.npz")
        if args.report_only:
            if not os.path.exists(npz):
                print(f"error: --report-only: no {npz}", file=sys.stderr)
                return 2
            cols = dict(np.load(npz))
        else:
            cols = collect(cfg, env, policy, stats, params, args.batches, cfg.seed)
            np.savez_compressed(npz, **cols)
        results[f"{temp:g}"] = report(cols, n_boot=args.boot, seed=cfg.seed)
        rep = results[f"{temp:g}"]
        meta[f"{temp:g}"] = {"best_confidence": best_variant(rep, "confidence/"),
                             "best_similarity": best_variant(rep, "similarity/"),
                             "best_consensus": best_variant(rep, "consensus/")}
        for name in (meta[f"{temp:g}"]["best_confidence"], meta[f"{temp:g}"]["best_similarity"],
                     meta[f"{temp:g}"]["best_consensus"],
                     "confidence/trainer", "advantage/trainer"):
            if name:
                r = rep[name]
                _say(f"[diagnose] T = {temp:g} {name}: within-group AUROC {r['within_group_auroc']:.3f} "
                     f"{np.round(r['within_group_auroc_ci95'], 3).tolist()}, top-1 lift {100 * r['top1_lift']:+.1f} "
                     f"points {np.round(100 * np.asarray(r['top1_lift_ci95']), 1).tolist()}, "
                     f"{r['mixed_groups']}/{r['groups']} groups with both outcomes")
    doc = {"policy": what, "suite": cfg.env.suite, "kind": cfg.policy.kind, "states": cfg.env.states,
           "batches": args.batches, "groups": cfg.ttrl.groups, "group_size": cfg.ttrl.group_size,
           "seed": cfg.seed, "tasks": cfg.env.tasks, "max_steps": cfg.env.max_steps,
           "go_no_go": {"within_group_auroc": 0.65, "top1_lift": 0.10}, "best": meta, "results": results}
    with open(os.path.join(out_dir, "diagnose.json"), "w") as f:
        json.dump(doc, f, indent=1, default=float)
    figure(results, os.path.join(out_dir, "diagnose.png"), f"{what}: {cfg.env.suite}, {cfg.env.states} states")
    _say(f"[diagnose] wrote {out_dir}/diagnose.json and diagnose.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
