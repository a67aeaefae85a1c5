"""Where the default main job's time goes: wall time, each stage's own report, and JAX's tracing, lowering
and XLA compilation (from ``JAX_LOG_COMPILES``), the largest programs named.

Runs ``python -m t2vla_jax.train`` (the default config, or the overrides given) in a fresh run folder, with
the persistent compilation cache off, as a first run on a fresh clone would; prints a table and writes JSON.

    python benchmarks/main_job_profile.py --json docs/measurements/main_job_profile_cpu.json
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import platform
import re
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
_EVENT = re.compile(r"Finished (tracing|jaxpr to MLIR module conversion|XLA compilation) (?:of )?(\S+?)(?: for jit)? "
                    r"in ([0-9.eE+-]+) sec")
_KIND = {"tracing": "trace_s", "jaxpr to MLIR module conversion": "lower_s", "XLA compilation": "compile_s"}


def parse(log: str) -> dict:
    """Totals and per-program sums of tracing, lowering and compilation in a JAX_LOG_COMPILES log, and the
    console lines of the stages (those starting with "[")."""
    totals = collections.Counter()
    programs = collections.defaultdict(collections.Counter)
    for kind, name, secs in _EVENT.findall(log):
        name = re.sub(r"^jit\((.*)\)$", r"\1", name)
        totals[_KIND[kind]] += float(secs)
        programs[name][_KIND[kind]] += float(secs)
        if kind == "XLA compilation":
            programs[name]["compiles"] += 1
    stages = [line for line in log.splitlines() if line.startswith("[")]
    return {"totals": {k: round(v, 2) for k, v in totals.items()},
            "programs": {n: {k: round(v, 2) for k, v in c.items()} for n, c in programs.items()},
            "stages": stages}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("overrides", nargs="*", help="key=value overrides for the main job")
    p.add_argument("--json", help="write the profile here")
    p.add_argument("--top", type=int, default=8, help="programs listed (by trace + lower + compile time)")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, T2VLA_NO_COMPILE_CACHE="1", JAX_LOG_COMPILES="1")
        cmd = [sys.executable, "-m", "t2vla_jax.train", f"run_dir={tmp}/run", "progress=false", *args.overrides]
        t0 = time.time()
        r = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
        wall = time.time() - t0
    log = r.stdout + r.stderr
    if r.returncode != 0:
        print(log[-3000:], file=sys.stderr)
        return r.returncode
    prof = parse(log)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    prof.update(wall_s=round(wall, 1), command=" ".join(["python -m t2vla_jax.train", *args.overrides]),
                commit=commit, date=time.strftime("%Y-%m-%d"), machine=f"{platform.machine()}, {os.cpu_count()} cores")
    print(f"wall {wall:.0f} s; tracing {prof['totals'].get('trace_s', 0):.0f} s, lowering "
          f"{prof['totals'].get('lower_s', 0):.0f} s, XLA compilation {prof['totals'].get('compile_s', 0):.0f} s "
          "(summed over threads)")
    for line in prof["stages"]:
        print("  " + line)
    cost = lambda c: c.get("trace_s", 0) + c.get("lower_s", 0) + c.get("compile_s", 0)  # noqa: E731
    print("| program | compiles | trace s | lower s | compile s |\n| --- | ---: | ---: | ---: | ---: |")
    for name, c in sorted(prof["programs"].items(), key=lambda kv: -cost(kv[1]))[:args.top]:
        print(f"| {name} | {c.get('compiles', 0):.0f} | {c.get('trace_s', 0):.1f} | {c.get('lower_s', 0):.1f} | "
              f"{c.get('compile_s', 0):.1f} |")
    if args.json:
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(args.json, "w") as f:
            json.dump(prof, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
