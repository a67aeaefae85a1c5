"""The single entrypoint: ``python -m t2vla_jax.train [--config FILE] [key.sub=value ...]``.

Stages (config field ``stage``):
  demos     scripted-expert demonstrations -> <run_dir>/demos.npz (+ demos.json)
  sft       behaviour cloning on them -> <run_dir>/sft (Orbax params + policy.json), loss curve
  eval      the policy at ttrl.base (default <run_dir>/sft) on every task's fixed initial states
  ttrl      T²VLA test-time RL from that policy: metrics, evaluations, checkpoints, plots, videos
  pipeline  demos -> sft -> ttrl (which evaluates before and after), then a before/after table

The default config runs the whole pipeline on two goal-suite tasks at CPU-sized shapes in a few minutes.
Everything a run writes goes to ``run_dir``: config.yaml, *.jsonl, tb/, eval/, plots/, videos/,
checkpoints/. One run_dir holds one run (t2vla_jax/rundir.py):
  resume=true     continues a killed ttrl run from its last checkpoint that restores (a damaged newer one
                  is moved to checkpoints/unrestorable/); refused if the config differs from the one in
                  checkpoints/fingerprint.json in a field that changes the computation (ttrl.epochs may
                  grow). With stage=pipeline it keeps the demos and the SFT policy already in sft/.
  overwrite=true  removes the run already in run_dir (checkpoints, metrics, evaluations, configs) first.
                  A ttrl or pipeline run with neither, into a run_dir holding checkpoints, is refused.
  config.yaml     the first attempt's resolved config; every later attempt in the same run_dir (a resume,
                  another stage) writes config.attempt2.yaml, config.attempt3.yaml, ... beside it.
Exit codes: 0 done, 2 a refused config, run_dir or input (before any work where it can be checked), 3 a
run stopped on a non-finite value.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import t2vla_jax  # noqa: F401  (JAX set-up first)
from t2vla_jax.stages import say
from t2vla_jax.ttrl_loop import RunStopped

DEFAULT_CONFIG = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "configs", "default.yaml")


def run(cfg):
    """Run ``cfg.stage`` into ``cfg.run_dir`` (refusals first: nothing in the folder changes before they pass)."""
    from t2vla_jax import bases, rundir, stages
    from t2vla_jax.ttrl_loop import run_ttrl

    cfg = bases.with_base_rules(cfg)  # the resolved rules are what the run folder's config.yaml records
    rundir.check(cfg)
    os.makedirs(cfg.run_dir, exist_ok=True)
    if rundir.main_process():
        gone = rundir.clear(cfg)
        if gone:
            say(f"[run] overwrite=true: removed the earlier run's {', '.join(gone)} from {cfg.run_dir}")
        path = rundir.write_config(cfg)
        if os.path.basename(path) != "config.yaml":
            say(f"[run] an earlier attempt's config.yaml is kept; this attempt's config is {path}")
    t0 = time.time()
    if cfg.stage == "demos":
        stages.run_demos(cfg)
    elif cfg.stage == "sft":
        stages.run_sft(cfg)
    elif cfg.stage == "eval":
        stages.run_eval(cfg)
    elif cfg.stage == "ttrl":
        run_ttrl(cfg)
    else:
        prepared = None
        if cfg.resume and rundir.sft_exists(cfg):  # checked against the config by rundir.check
            say(f"[demos] resume=true: skipped, the SFT policy made from them is kept in {cfg.sft_dir}")
            say(f"[sft] resume=true: skipped, keeping the SFT policy in {cfg.sft_dir}")
        else:
            env = stages.make_env(cfg)
            early = []  # compiles on the idle core while the demos' compiled program runs, then SFT trains
            data = stages.run_demos(cfg, env, on_compiled=lambda: early.append(_precompile(cfg, env)))
            prepared = _precompile(cfg, env, data, early[0] if early else None)
            stages.run_sft(cfg, data)
        run_ttrl(cfg, prepared)
    say(f"[{cfg.stage}] done in {time.time() - t0:.0f} s; outputs in {cfg.run_dir}")
    return cfg


def _precompile(cfg, env, data=None, early=None):
    """The TTRL stage's programs, compiling in the background (``precompile``) while the pipeline goes on.

    Called first without ``data`` once the demos' program is compiled (``demos.generate``'s
    ``on_compiled``): the programs take the action statistics as an argument and need only their layout, the
    experts' (``demos.expected_stats``), so they compile while the demos run and SFT trains. Called again
    with the demos: ``early`` is kept when the demos' statistics have that layout, else the programs are
    started for theirs. Not before the demos' own compilation: the two then compete for the interpreter and
    the cores (the demos took 98 s instead of 47 s, and the job was no faster: docs/PERFORMANCE.md)."""
    from envs.env import observation_spec
    from t2vla_jax import demos, precompile

    if data is not None:
        stats = demos.action_stats(data)
        if early is not None and early.matches(stats):
            return early
        if early is not None:
            say("[ttrl] the demos' action statistics have another layout than the experts' usual one: "
                "compiling the evaluation and the epoch for theirs")
    prepared = precompile.start(cfg, env, demos.expected_stats() if data is None else stats,
                                observation_spec(cfg.env.image_size, cfg.env.wrist_camera))
    if prepared is not None and (data is None or early is None):
        say("[ttrl] compiling the evaluation and the epoch in the background while the pipeline goes on")
    return prepared


def _compilation_cache() -> None:
    """Keep compiled XLA programs on disk between runs (MJX functions take ~40 s each to compile on CPU);
    JAX_COMPILATION_CACHE_DIR overrides the place, T2VLA_NO_COMPILE_CACHE=1 turns it off."""
    import jax

    if os.environ.get("T2VLA_NO_COMPILE_CACHE") == "1":
        return
    path = os.environ.get("JAX_COMPILATION_CACHE_DIR") or os.path.join(os.path.expanduser("~"), ".cache",
                                                                        "t2vla_jax", "jax")
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def main(argv: list[str] | None = None) -> int:
    from t2vla_jax.config import ConfigError, describe, load_config

    p = argparse.ArgumentParser(prog="python -m t2vla_jax.train", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=f"config fields, as a run without overrides sets them ({os.path.relpath(DEFAULT_CONFIG)} over "
                                       "the built-in defaults; override any with key.sub=value):\n"
                                       + describe(DEFAULT_CONFIG if os.path.exists(DEFAULT_CONFIG) else None))
    p.add_argument("--config", default=None, help=f"YAML config (default: {os.path.relpath(DEFAULT_CONFIG)})")
    p.add_argument("overrides", nargs="*", help="key.sub=value overrides, applied after the file")
    args = p.parse_args(argv)
    path = args.config or (DEFAULT_CONFIG if os.path.exists(DEFAULT_CONFIG) else None)
    if path is None:  # e.g. an installed wheel, which carries no configs/ folder
        print(f"[config] {DEFAULT_CONFIG} is not there: running the built-in defaults (the trainer's "
              "full-size settings, meant for a GPU); pass --config FILE for another", file=sys.stderr)
    try:
        cfg = load_config(path, args.overrides)
    except ConfigError as e:
        print(f"config error: {e}", file=sys.stderr)
        return 2
    _compilation_cache()
    if os.environ.get("T2VLA_DISTRIBUTED") == "1":  # multi-host: every host runs the same command
        import jax

        jax.distributed.initialize()
    try:
        run(cfg)
    except RunStopped as e:
        print(f"run stopped: {e}", file=sys.stderr)
        return 3
    except (FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
