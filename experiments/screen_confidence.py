"""Which summary of a rollout's per-chunk log-probs ranks its successes, beyond when the rollout stopped?
From the per-rollout records of T²VLA runs (``ttrl.record_rollouts=true``; ``chunk_logp`` holds one mean
log-prob per chunk of the effective horizon), for one epoch (default 1: the base's own rollouts), per run:

  mean        the trainer's confidence (Eq. 3 over the effective horizon)
  first_k     the mean over the first k chunks only (``ttrl.confidence_chunks: k``)
  lowest_q    the mean of the lowest q-fraction of the chunks (a bottleneck of confidence)
  min         the least confident chunk

and for each the within-group AUROC for success, the same once its within-group linear dependence on the
effective length is removed (``signal_stats.length_neutral``), and the top-1 lift of its most confident
rollout. Success is read only to report; run it on selection-state runs to choose.

    python -m experiments.screen_confidence RUN_DIR [RUN_DIR ...] [--epoch 1] [--out-json FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

from t2vla_jax import runlog, signal_stats

FIRST_K = (3, 5, 8, 12)
LOWEST_Q = (0.2, 0.5)


def scores(chunk_logp: np.ndarray) -> dict[str, np.ndarray]:
    """Every candidate summary of (N, C) per-chunk log-probs, nan past each rollout's effective horizon."""
    lp = np.asarray(chunk_logp, float)
    ok = np.isfinite(lp)
    out = {"mean": np.where(ok, lp, 0.0).sum(1) / np.maximum(ok.sum(1), 1)}
    for k in FIRST_K:
        m = ok & (np.arange(lp.shape[1])[None] < k)
        out[f"first_{k}"] = np.where(m, lp, 0.0).sum(1) / np.maximum(m.sum(1), 1)
    for q in LOWEST_Q:
        vals = []
        for row in lp:
            v = np.sort(row[np.isfinite(row)])
            vals.append(v[:max(1, int(np.ceil(q * v.size)))].mean() if v.size else 0.0)
        out[f"lowest_{q:g}"] = np.asarray(vals)
    out["min"] = np.where(ok, lp, np.inf).min(1)
    out["min"] = np.where(np.isfinite(out["min"]), out["min"], 0.0)
    return out


def screen(cols: dict, epoch: int = 1) -> dict:
    m = (cols["epoch"] == epoch) & cols["valid"].astype(bool)
    s = cols["success"][m].astype(float)
    g, length = cols["group"][m], cols["length"][m].astype(float)
    rows = {}
    for name, x in scores(cols["chunk_logp"][m]).items():
        rows[name] = {"auroc": signal_stats.within_group_auroc(x, s, g),
                      "auroc_length_neutral": signal_stats.within_group_auroc(
                          signal_stats.length_neutral(x, length, g), s, g),
                      "top1_lift": signal_stats.top1_lift(x, s, g)}
    return {"epoch": epoch, "rollouts": int(m.sum()), "success": float(s.mean()), "scores": rows}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--epoch", type=int, default=1)
    ap.add_argument("--out-json")
    args = ap.parse_args(argv)
    results = {os.path.basename(os.path.normpath(r)): screen(runlog.read_rollouts(r), args.epoch) for r in args.runs}
    names = list(next(iter(results.values()))["scores"])
    print(f"epoch {args.epoch}; within-group AUROC / length-neutral AUROC / top-1 lift (points)\n")
    print("| score | " + " | ".join(results) + " |")
    print("| --- |" + " --- |" * len(results))
    for n in names:
        cells = [f"{r['scores'][n]['auroc']:.2f} / {r['scores'][n]['auroc_length_neutral']:.2f} / "
                 f"{100 * r['scores'][n]['top1_lift']:+.1f}" for r in results.values()]
        print(f"| {n} | " + " | ".join(cells) + " |")
    if args.out_json:
        with open(args.out_json, "w") as f:
            json.dump(results, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
