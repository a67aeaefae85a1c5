"""Base policies: a folder holding ``params/`` (Orbax) and ``policy.json``, written by the ``sft`` stage or by
``python -m t2vla_jax.calibrate``; test-time RL starts from one.

Everything that reads or writes ``policy.json`` lives here: the one schema (``metadata``) with the value a
base made before a field existed had (``LEGACY``), the check that a config can load a base
(``check_matches``), loading it into a run (``load``) or on its own with the env it was made in
(``load_standalone``), the greedy rules a base records and ``policy.decode: null`` / ``policy.execute: null``
take (``with_base_rules``), a measured rule made a base's own (``set_rule``), and ``bases.json``
(``write_index``). From the shell::

    python -m t2vla_jax.bases set-rule --base bases/spatial_discrete_full --rule mean \\
        --measured docs/measurements/decode_rules/spatial_discrete_full_cpu.json
    python -m t2vla_jax.bases index bases
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys

# What a base made before a field was recorded had: the value in force then. ``policy.*`` fields a base
# does not record take PolicyConfig's defaults (``policy_settings``); these are the others.
LEGACY = {"image_size": 32, "wrist_camera": False, "speed_range": [0.55, 1.0], "augment_px": 2,
          "decode": "argmax", "flow_expert": "mlp"}

# policy.* fields that do not shape the parameters: a run may set them unlike the base (the flow noise used
# for RL, the greedy rule, the SFT-only object frame, the actions executed per chunk, the flow confidence).
FREE_POLICY_FIELDS = ("noise_level", "decode", "decode_sigma", "object_frame", "execute", "flow_confidence",
                      "flow_confidence_draws", "flow_confidence_bandwidth")


def read_meta(path: str) -> dict:
    """The base's ``policy.json`` (FileNotFoundError naming the stage that makes one when it is missing)."""
    from t2vla_jax import checkpoint

    return checkpoint.load_policy_meta(path)


def metadata(policy: dict, stats, *, suite: str, tasks, image_size: int, wrist_camera: bool, demos: dict,
             sft: dict, **extra) -> dict:
    """The ``policy.json`` of a new base: its policy settings, action statistics, the env it sees, how its
    demonstrations and SFT were made, and any ``extra`` (calibrate's regime, tag and band; the SFT loss)."""
    return {"policy": dict(policy), "action_stats": stats.to_json(), "suite": suite, "tasks": list(tasks),
            "image_size": int(image_size), "wrist_camera": bool(wrist_camera), "demos": dict(demos),
            "sft": dict(sft), **extra}


def save(path: str, params, meta: dict) -> str:
    from t2vla_jax import checkpoint

    return checkpoint.save_policy(path, params, meta)


def policy_settings(meta: dict) -> dict:
    """The base's ``policy.*`` settings, a field it does not record at the default it had when it was made."""
    from t2vla_jax.config import PolicyConfig

    return {**dataclasses.asdict(PolicyConfig()), **meta["policy"]}


def check_matches(cfg, meta: dict, where: str | None = None) -> None:
    """Raise ValueError, before any compilation, if the base described by ``meta`` cannot be loaded under
    ``cfg``: other policy settings that shape the parameters, another suite, image size or camera set."""
    where = where or cfg.base_dir
    have = policy_settings(meta)
    diff = {k: (have.get(k), v) for k, v in cfg.to_dict()["policy"].items()
            if have.get(k) != v and k not in FREE_POLICY_FIELDS}
    if diff:
        raise ValueError(f"the base policy at {where!r} was trained with different policy settings "
                         f"(field: (base, config)): {diff}")
    if meta.get("suite") not in (None, cfg.env.suite):
        raise ValueError(f"the base policy at {where!r} was trained on the {meta['suite']!r} suite; set "
                         f"env.suite: {meta['suite']} (the config has {cfg.env.suite!r})")
    image_size = meta.get("image_size", LEGACY["image_size"])
    if image_size != cfg.env.image_size:
        raise ValueError(f"the base policy at {where!r} sees {image_size}-pixel images; set "
                         f"env.image_size: {image_size} (the config has {cfg.env.image_size})")
    wrist = meta.get("wrist_camera", LEGACY["wrist_camera"])
    if wrist != cfg.env.wrist_camera:
        raise ValueError(f"the base policy at {where!r} was trained {'with' if wrist else 'without'} the wrist "
                         f"camera; set env.wrist_camera: {str(bool(wrist)).lower()}")


def load(cfg, policy, meta: dict | None = None):
    """(params, action statistics, meta) of the base at ``cfg.base_dir``, checked against ``cfg``."""
    from envs.env import observation_spec
    from t2vla_jax import checkpoint
    from t2vla_jax.actions import ActionStats

    meta = read_meta(cfg.base_dir) if meta is None else meta
    check_matches(cfg, meta)
    like = checkpoint.params_like(policy, observation_spec(cfg.env.image_size, cfg.env.wrist_camera))
    return checkpoint.load_policy(cfg.base_dir, like), ActionStats.from_json(meta["action_stats"]), meta


def load_standalone(path: str, decode: str | None = None):
    """(meta, policy, env, params, stats) of a base folder with the env it was made in; ``decode`` overrides
    a discrete base's greedy rule. For tools that take a base rather than a config."""
    from envs.env import make_suite, observation_spec
    from t2vla_jax import checkpoint
    from t2vla_jax.actions import ActionStats
    from t2vla_jax.config import PolicyConfig
    from t2vla_jax.policies import make_policy

    meta = read_meta(path)
    if decode is not None and meta["policy"]["kind"] == "discrete":
        meta = dict(meta, policy=dict(meta["policy"], decode=decode))
    policy = make_policy(PolicyConfig(**meta["policy"]))
    wrist = meta.get("wrist_camera", LEGACY["wrist_camera"])
    image_size = meta.get("image_size", LEGACY["image_size"])
    env, _ = make_suite(meta["suite"], image_size=image_size, tasks=meta["tasks"], wrist_camera=wrist)
    params = checkpoint.load_policy(path, checkpoint.params_like(policy, observation_spec(image_size, wrist)))
    return meta, policy, env, params, ActionStats.from_json(meta["action_stats"])


def recorded_rules(meta: dict) -> dict:
    """The greedy decoding rule and actions per chunk a base was calibrated with (legacy: argmax, whole
    chunks)."""
    pol = meta["policy"]
    return {"decode": pol.get("decode") or LEGACY["decode"], "execute": pol.get("execute") or pol.get("horizon", 8)}


def with_base_rules(cfg):
    """``cfg`` with ``policy.decode: null`` and ``policy.execute: null`` replaced by the rules the base
    records (so a shipped base evaluates as its table says), validated again; without a base to read (the
    sft and pipeline stages make it), argmax and whole chunks. ``cfg`` itself is not changed."""
    from t2vla_jax.config import validate

    pol = cfg.policy
    if pol.decode is not None and pol.execute is not None:
        return cfg
    rules = {"decode": "argmax", "execute": pol.horizon}
    if cfg.stage in ("eval", "ttrl") and os.path.exists(os.path.join(cfg.base_dir, "policy.json")):
        rules = recorded_rules(read_meta(cfg.base_dir))
    pol = dataclasses.replace(pol, decode=pol.decode if pol.decode is not None else rules["decode"],
                              execute=pol.execute if pol.execute is not None else rules["execute"])
    return validate(dataclasses.replace(cfg, policy=pol))


# -------------------------------------------------------------------------------------------------
def index_entry(meta: dict, overall: dict, calib: dict) -> dict:
    """One base's row of ``bases.json``, read back from its folder's files."""
    pol, sft, demos = meta["policy"], meta.get("sft", {}), meta["demos"]
    rules = recorded_rules(meta)
    return {"steps": calib["chosen_steps"], "success": overall["rate"], "ci95": overall["ci95"],
            "schedule_steps": sft.get("schedule_steps"),  # null: made before it was recorded
            "per_task": demos["per_task"], "size": pol.get("size"),
            "seed": demos.get("seed"),  # calibrate's --seed: the demonstrations' and SFT's alike
            "image_size": meta.get("image_size", LEGACY["image_size"]), "keypoints": pol.get("keypoints", 0),
            "object_aux": pol.get("object_aux", 0.0), "object_frame": pol.get("object_frame", "world"),
            "flow_expert": pol.get("flow_expert", LEGACY["flow_expert"]) if pol["kind"] == "flow" else None,
            "wrist_camera": meta.get("wrist_camera", LEGACY["wrist_camera"]),
            "augment_px": sft.get("augment_px", LEGACY["augment_px"]),
            "speed_range": demos.get("speed_range", LEGACY["speed_range"]), "band": calib["band"],
            "decode": rules["decode"] if pol["kind"] == "discrete" else None,
            "execute": rules["execute"],
            "stopped": calib.get("stopped"),  # why SFT stopped (band, budget, schedule)
            "curve": calib["curve"]}


def write_index(out: str) -> dict:
    """``OUT/bases.json``: every base folder under ``out`` with its success, CI, demonstrations, pace range,
    band and success-vs-steps curve, read back from the folders."""
    index = {}
    for name in sorted(os.listdir(out)):
        path = os.path.join(out, name)
        if not os.path.exists(os.path.join(path, "calibration.json")):
            continue
        meta = read_meta(path)
        with open(os.path.join(path, "eval.json")) as f:
            overall = json.load(f)["overall"]
        with open(os.path.join(path, "calibration.json")) as f:
            calib = json.load(f)
        index.setdefault(meta["suite"], {})[meta["regime"] + meta.get("tag", "")] = index_entry(meta, overall, calib)
    # the success on both sets of initial states (experiments.record_base_sets) is not in the folders:
    # keep it for every base that is still the one it was measured on (same steps and success)
    old_path = os.path.join(out, "bases.json")
    if os.path.exists(old_path):
        with open(old_path) as f:
            old = json.load(f)
        for suite, regimes in index.items():
            for regime, entry in regimes.items():
                prev = old.get(suite, {}).get(regime, {})
                if (prev.get("steps"), prev.get("success")) == (entry["steps"], entry["success"]):
                    entry.update({k: prev[k] for k in ("selection", "evaluation") if k in prev})
    with open(old_path, "w") as f:
        json.dump(index, f, indent=1)
    return index


def set_rule(base: str, rule: str, measured_path: str, execute: int | None = None) -> dict:
    """Make a measured greedy rule the base's own: record it in ``policy.json`` (``policy.decode``, and with
    ``execute`` ``policy.execute``), replace ``eval.json``/``eval.md`` by that rule's table from a
    ``python -m experiments.sampling_gap --decodes`` result on all 50 evaluation states per task, add the
    re-evaluation to ``calibration.json`` (its curve stays as measured) and rebuild ``bases.json``.
    Returns the new summary; ValueError names what does not fit."""
    from t2vla_jax import evaluate
    from t2vla_jax.policies.discrete import parse_decode_rule

    name, sigma = parse_decode_rule(rule)
    meta = read_meta(base)
    with open(measured_path) as f:
        measured = json.load(f)
    if meta["policy"]["kind"] != "discrete":
        raise ValueError(f"{base} is a {meta['policy']['kind']} policy; decoding rules are the discrete policy's")
    if os.path.normpath(measured["base"]) != os.path.normpath(base):
        raise ValueError(f"{measured_path} measured {measured['base']!r}, not {base!r}")
    if measured.get("checkpoint"):
        raise ValueError(f"{measured_path} measured a run's checkpoint ({measured['checkpoint']}), not the base")
    if measured["inits"] != 50:
        raise ValueError(f"{measured_path} used {measured['inits']} initial states per task; a base's table uses all 50")
    rows = {r["mode"]: r for r in measured["rows"]}
    mode = f"greedy {rule}" + (f" exec {execute}" if execute is not None else "")
    row = rows.get(mode)
    if row is None and execute == meta["policy"].get("horizon", 8):
        row = rows.get(f"greedy {rule}")  # the whole chunk, measured without --execute
    if row is None:
        raise ValueError(f"{measured_path} has no row {mode!r}; it has {sorted(rows)}")

    summary = evaluate.summarize(row["per_episode"], meta["tasks"], measured["inits"], meta["suite"])
    meta["policy"]["decode"] = name
    if sigma:
        meta["policy"]["decode_sigma"] = sigma
    if execute is not None:
        meta["policy"]["execute"] = execute
    with open(os.path.join(base, "policy.json"), "w") as f:
        json.dump(meta, f, indent=1)
    with open(os.path.join(base, "eval.json"), "w") as f:
        json.dump(summary, f, indent=1)
    executes = f", executing {execute} actions per chunk" if execute is not None else ""
    title = (f"{meta['suite']} {meta['regime']} ({meta['sft']['steps']} SFT steps), greedy decoding '{rule}'"
             f"{executes} (re-evaluated on {measured['device']}: {measured_path})")
    with open(os.path.join(base, "eval.md"), "w") as f:
        f.write(evaluate.markdown_table(summary, title) + "\n")
    calib_path = os.path.join(base, "calibration.json")
    with open(calib_path) as f:
        calib = json.load(f)
    calib["decode_reevaluation"] = {"rule": rule, "execute": execute, "measured": measured_path,
                                    "device": measured["device"],
                                    "rows": {m: {"rate": r["rate"], "ci95": r["ci95"]} for m, r in rows.items()}}
    with open(calib_path, "w") as f:
        json.dump(calib, f, indent=1)
    write_index(os.path.dirname(os.path.normpath(base)) or ".")
    return summary


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m t2vla_jax.bases", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("set-rule", help="make a measured greedy decoding rule a base's own")
    s.add_argument("--base", required=True)
    s.add_argument("--rule", required=True, help="argmax, mean or smoothed:SIGMA, as passed to --decodes")
    s.add_argument("--measured", required=True, help="the JSON written by python -m experiments.sampling_gap --out")
    s.add_argument("--execute", type=int, default=None, metavar="K",
                   help="also execute K actions of each chunk (the measured row 'greedy RULE exec K')")
    i = sub.add_parser("index", help="rebuild OUT/bases.json from the base folders in OUT")
    i.add_argument("out")
    args = p.parse_args(argv)
    try:
        if args.command == "index":
            index = write_index(args.out)
            print(f"{os.path.join(args.out, 'bases.json')}: {sum(len(v) for v in index.values())} bases")
            return 0
        summary = set_rule(args.base, args.rule, args.measured, args.execute)
    except (ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    o = summary["overall"]
    executes = f", executing {args.execute} per chunk" if args.execute is not None else ""
    print(f"{args.base}: decode {args.rule}{executes}, {100 * o['rate']:.1f}% "
          f"[{100 * o['ci95'][0]:.1f}, {100 * o['ci95'][1]:.1f}]")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
