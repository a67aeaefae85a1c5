"""A run folder holds one run: the checks ``train.run`` makes before any work, and the files that keep
the attempts of a run apart.

* A ttrl or pipeline run with ``resume=false`` into a folder whose ``checkpoints/`` holds a checkpoint is
  refused (RunDirError, exit 2), unless ``overwrite=true``, which first removes that run's test-time RL
  outputs (``TTRL_OUTPUTS``) and its configs.
* ``checkpoints/fingerprint.json`` records the resolved config fields that change what test-time RL
  computes (``fingerprint``); ``resume=true`` with another value of any of them is refused, naming each.
* ``config.yaml`` is the first attempt's resolved config; each later attempt in the folder (a resume, a
  rerun of a stage) writes ``config.attempt2.yaml``, ``config.attempt3.yaml``, ...
* ``resume=true`` with ``stage=pipeline`` keeps an SFT policy already in ``sft/`` (``keep_sft``) after
  checking that it was made with this config's demonstration and SFT settings.
"""

from __future__ import annotations

import glob
import json
import os
import shutil

FINGERPRINT = "fingerprint.json"
# What a ttrl run writes into its run folder; overwrite=true removes these (and config*.yaml).
TTRL_OUTPUTS = ("checkpoints", "metrics.jsonl", "tb/ttrl", "eval/epoch_*", "videos/epoch_*", "rollouts",
                "plots/trajectories_epoch_*", "plots/learning_curves.png", "plots/confidence_vs_success.png",
                "confidence_vs_success.json", "result.json")
# ttrl fields that leave the computation of the epochs unchanged: how long, how often it saves, what it
# records. ttrl.epochs does shape the cosine schedule, so it counts under schedule: cosine.
_TTRL_FREE = ("epochs", "checkpoint_every", "keep_checkpoints", "record_rollouts")
# sft fields a kept SFT policy may differ in: logging and where it is saved
_SFT_FREE = ("log_every", "checkpoint")


class RunDirError(ValueError):
    """The run folder holds a run this config cannot continue or must not mix with; the message says what
    to pass instead."""


def main_process() -> bool:
    """One process writes the run folder's own files (several hosts may share it)."""
    if os.environ.get("T2VLA_DISTRIBUTED") != "1":
        return True
    import jax

    return jax.process_index() == 0


def checkpoints_dir(cfg) -> str:
    return os.path.join(cfg.run_dir, "checkpoints")


def checkpoint_epochs(cfg) -> list[int]:
    """The epochs of the finished checkpoints in the run folder (Orbax names each folder by its step;
    a save in progress has another name), read from the folder names without starting Orbax."""
    d = checkpoints_dir(cfg)
    if not os.path.isdir(d):
        return []
    return sorted(int(n) for n in os.listdir(d) if n.isdigit() and os.path.isdir(os.path.join(d, n)))


def fingerprint(cfg) -> dict:
    """``{"field.path": value}`` for every resolved config field that changes what test-time RL computes
    from its base: seed, env.*, policy.*, reward.*, and ttrl.* but its length, checkpoint cadence and
    recording switches. Not run_dir, resume, overwrite, progress, eval.* (evaluation reads the policy,
    it does not change it), demos.* and sft.* (the base's own record covers them)."""
    d = cfg.to_dict()
    out = {"seed": d["seed"]}
    for section in ("env", "policy", "reward", "ttrl"):
        for k, v in d[section].items():
            if section == "ttrl" and k in _TTRL_FREE and not (k == "epochs" and cfg.ttrl.schedule == "cosine"):
                continue
            if section == "ttrl" and k == "base" and v is not None:
                v = os.path.normpath(v)
            out[f"{section}.{k}"] = v
    return out


def write_fingerprint(cfg) -> str:
    path = os.path.join(checkpoints_dir(cfg), FINGERPRINT)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(fingerprint(cfg), f, indent=1)
    os.replace(tmp, path)  # a kill mid-write leaves the previous file whole
    return path


def read_fingerprint(cfg) -> dict | None:
    path = os.path.join(checkpoints_dir(cfg), FINGERPRINT)
    if not os.path.exists(path):
        return None
    try:
        with open(path) as f:
            data = json.load(f)
    except (OSError, ValueError) as e:
        raise RunDirError(f"{path} is not readable JSON ({e}); restore it, or pass overwrite=true to start the "
                          "run again") from None
    if not isinstance(data, dict):
        raise RunDirError(f"{path} must hold a mapping of config fields; restore it, or pass overwrite=true")
    return data


def fingerprint_diff(old: dict, new: dict) -> dict:
    """{field: (old, new)} over the fields both record (one added later is not compared)."""
    return {k: (old[k], new[k]) for k in new if k in old and old[k] != new[k]}


def _fields(diff: dict) -> str:
    """``{field: (was, is)}`` as "field: was -> is; ..." for an error message."""
    return "; ".join(f"{k}: {a!r} -> {b!r}" for k, (a, b) in diff.items())


def _uses_ttrl(cfg) -> bool:
    return cfg.stage in ("ttrl", "pipeline")


def check(cfg) -> None:
    """Raise RunDirError, before anything is computed or written, if this run would mix with or contradict
    the run already in ``cfg.run_dir``."""
    if not _uses_ttrl(cfg):
        return
    epochs = checkpoint_epochs(cfg)
    where = checkpoints_dir(cfg)
    if epochs and not cfg.resume and not cfg.overwrite:
        raise RunDirError(f"run_dir {cfg.run_dir!r} already holds a run (checkpoints of epochs "
                          f"{', '.join(map(str, epochs))} in {where}); pass resume=true to continue it, "
                          "overwrite=true to replace it, or choose another run_dir")
    if cfg.resume and epochs:
        old = read_fingerprint(cfg)
        diff = fingerprint_diff(old, fingerprint(cfg)) if old is not None else {}
        if diff:
            raise RunDirError(f"resume=true: the config differs from the run in {where} ({FINGERPRINT}, old -> new) "
                              f"in {_fields(diff)}; resume with the run's values, pass overwrite=true to replace it, or "
                              "choose another run_dir")
        if epochs[-1] > cfg.ttrl.epochs:
            raise RunDirError(f"resume=true: the run in {where} has reached epoch {epochs[-1]}, past "
                              f"ttrl.epochs={cfg.ttrl.epochs}; set ttrl.epochs >= {epochs[-1]}")
    if cfg.resume and cfg.stage == "pipeline" and sft_exists(cfg):
        check_kept_sft(cfg)


def clear(cfg) -> list[str]:
    """overwrite=true: remove the earlier run's test-time RL outputs and configs; the paths removed."""
    if not (cfg.overwrite and _uses_ttrl(cfg)):
        return []
    gone = []
    for pattern in TTRL_OUTPUTS + ("config.yaml", "config.attempt*.yaml"):
        for path in sorted(glob.glob(os.path.join(glob.escape(cfg.run_dir), pattern))):
            if os.path.isdir(path) and not os.path.islink(path):
                shutil.rmtree(path)
            else:
                os.remove(path)
            gone.append(os.path.relpath(path, cfg.run_dir))
    return gone


def config_path(run_dir: str, attempt: int) -> str:
    return os.path.join(run_dir, "config.yaml" if attempt == 1 else f"config.attempt{attempt}.yaml")


def write_config(cfg) -> str:
    """The resolved config of this attempt: config.yaml for the first, config.attemptN.yaml after it; an
    earlier attempt's file is never rewritten."""
    import yaml

    attempt = 1
    while True:
        path = config_path(cfg.run_dir, attempt)
        try:
            with open(path, "x") as f:  # exclusive: two attempts never take one name
                yaml.safe_dump(cfg.to_dict(), f, sort_keys=False)
            return path
        except FileExistsError:
            attempt += 1


# -------------------------------------------------------------------------------------------------
def sft_exists(cfg) -> bool:
    """save_policy writes policy.json after the (atomic) Orbax params: with it, the SFT policy is whole."""
    return os.path.exists(os.path.join(cfg.sft_dir, "policy.json"))


def check_kept_sft(cfg) -> None:
    """Raise RunDirError if the SFT policy in ``cfg.sft_dir`` was made with other SFT or demonstration
    settings than this config's (the policy settings are checked where the base is loaded)."""
    from t2vla_jax import bases

    meta = bases.read_meta(cfg.sft_dir)
    want = cfg.to_dict()
    diff = {f"sft.{k}": (v, want["sft"][k]) for k, v in (meta.get("sft") or {}).items()
            if k in want["sft"] and k not in _SFT_FREE and v != want["sft"][k]}
    made = meta.get("demos") or {}
    for key, field, value in (("per_task", "demos.per_task", cfg.demos.per_task), ("seed", "seed", cfg.seed)):
        if key in made and made[key] != value:
            diff[field] = (made[key], value)
    if diff:
        raise RunDirError(f"resume=true keeps the SFT policy in {cfg.sft_dir}, made with other settings (kept -> "
                          f"config) in {_fields(diff)}; resume with its values, pass overwrite=true with resume=false to "
                          "train it again, or choose another run_dir")
    try:
        bases.check_matches(cfg, meta, cfg.sft_dir)
    except ValueError as e:
        raise RunDirError(f"resume=true keeps the SFT policy in {cfg.sft_dir}, but {e}") from None
