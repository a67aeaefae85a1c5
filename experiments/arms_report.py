"""Read the run folders of a multi-arm, multi-seed test-time RL experiment and report it.

    python -m experiments.arms_report ROOT [--out-json FILE] [--figure-dir DIR]

A run folder is ``ROOT/<label>`` as ``experiments/run_arms.sh`` writes it; labels ending in ``_s<seed>``
are seeds of one arm (``spatial_oracle_s0``, ``spatial_oracle_s1`` -> arm ``spatial_oracle``). For every
run: greedy and sampled success (with Wilson 95% intervals) at each evaluation, and the training curves
(train-rollout success, clip fraction, approximate KL, entropy, reward); for every arm: the mean over
seeds at the last evaluation and how many seeds' intervals lie wholly above the base's. One figure per
suite (arms side by side), a Markdown table on stdout, everything as JSON.

Every evaluation writes its per-episode outcomes, and the arms of one seed meet the same fixed states, so
arms compare in pairs, episode by episode: ``--paired-against ARM`` adds, for every other arm, the greedy
difference to ARM at the last evaluation (and to the base, epoch 0), per seed and as the mean over seeds,
with a paired bootstrap 95% interval (seeds resampled, then episodes within each seed, one draw shared by
both arms). Pairing cancels the states' difficulty; resampling seeds keeps the spread between seeds. A run whose
evaluation files hold no per-episode outcomes (written before they were recorded) shows "-". The same
tables for the sampled success follow (each evaluation samples with the run's seed as its key, so the arms of
one seed draw the same noise and their sampled episodes pair too), and the greedy and sampled differences from
the counts alone (unpaired, for evaluations written before their episodes were recorded).
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import re
import sys

CURVES = ("train_success", "clip_frac", "approx_kl", "entropy", "reward", "kl")


def load_run(folder: str) -> dict | None:
    evals = []
    for path in sorted(glob.glob(os.path.join(folder, "eval", "epoch_*.json"))):
        with open(path) as f:
            s = json.load(f)
        e = {"epoch": int(re.findall(r"epoch_(\d+)", path)[-1]), "greedy": s["overall"]["rate"],
             "greedy_ci95": s["overall"]["ci95"], "episodes": s["overall"]["episodes"], "states": s.get("states"),
             "outcomes": s.get("episodes")}
        if "sampled" in s:
            e.update(sampled=s["sampled"]["overall"]["rate"], sampled_ci95=s["sampled"]["overall"]["ci95"],
                     sampled_outcomes=s["sampled"].get("episodes"))
        evals.append(e)
    if not evals:
        return None
    rows = []
    metrics = os.path.join(folder, "metrics.jsonl")
    if os.path.exists(metrics):
        with open(metrics) as f:
            rows = [json.loads(line) for line in f if line.strip()]
    rows = [r for r in rows if "loss" in r]
    cfg = {}
    if os.path.exists(os.path.join(folder, "config.yaml")):
        import yaml

        with open(os.path.join(folder, "config.yaml")) as f:
            cfg = yaml.safe_load(f)
    return {"evals": evals, "curves": {k: [r.get(k) for r in rows] for k in CURVES},
            "epochs_done": len(rows), "suite": cfg.get("env", {}).get("suite"),
            "mode": cfg.get("reward", {}).get("mode"), "base": cfg.get("ttrl", {}).get("base")}


def arm_of(label: str) -> tuple[str, int | None]:
    m = re.match(r"(.+)_s(\d+)$", label)
    return (m.group(1), int(m.group(2))) if m else (label, None)


def summarize(runs: dict) -> dict:
    arms: dict = {}
    for label, run in runs.items():
        arm, seed = arm_of(label)
        arms.setdefault(arm, {"suite": run["suite"], "mode": run["mode"], "base": run["base"], "seeds": {}})
        arms[arm]["seeds"][seed] = run
    for arm in arms.values():
        lasts = [r["evals"][-1] for r in arm["seeds"].values()]
        firsts = [r["evals"][0] for r in arm["seeds"].values()]
        # each seed's own epoch-0 evaluation is its base: on a GPU the same base and states can differ by a
        # point or two between runs, so a seed is compared with its own, and the table shows their mean
        arm["base_greedy_per_seed"] = [e["greedy"] for e in firsts]
        arm["base_greedy"] = sum(arm["base_greedy_per_seed"]) / len(firsts)
        arm["base_greedy_ci95_per_seed"] = [e["greedy_ci95"] for e in firsts]
        sampled = [e.get("sampled") for e in firsts]
        arm["base_sampled"] = None if None in sampled else sum(sampled) / len(sampled)
        arm["last_epoch"] = [e["epoch"] for e in lasts]
        arm["greedy_mean"] = sum(e["greedy"] for e in lasts) / len(lasts)
        arm["greedy_per_seed"] = [e["greedy"] for e in lasts]
        if all("sampled" in e for e in lasts):
            arm["sampled_mean"] = sum(e["sampled"] for e in lasts) / len(lasts)
            arm["sampled_per_seed"] = [e["sampled"] for e in lasts]
        pairs = list(zip(lasts, arm["base_greedy_ci95_per_seed"]))
        arm["seeds_above_base_ci"] = sum(e["greedy_ci95"][0] > base[1] for e, base in pairs)
        arm["seeds_below_base_ci"] = sum(e["greedy_ci95"][1] < base[0] for e, base in pairs)
        arm["n_seeds"] = len(lasts)
    return arms


def _outcomes(evaluation: dict, key: str = "outcomes"):
    import numpy as np

    bits = evaluation.get(key)
    return None if bits is None else np.array([c == "1" for c in bits], dtype=float)


def _final_outcomes(run: dict, key: str = "outcomes"):
    """Outcomes of the run's evaluation after training; None for a run stopped before it (its last
    evaluation is epoch 0's, the base's)."""
    last = run["evals"][-1]
    return _outcomes(last, key) if last["epoch"] > 0 else None


def _counted_outcomes(evaluation: dict, which: str = "sampled"):
    """The greedy or sampled success of an evaluation as a vector of its count of ones (the order unknown):
    what an unpaired comparison can use where the episodes were not recorded."""
    import numpy as np

    if evaluation.get(which) is None:
        return None
    n = evaluation["episodes"]
    k = int(round(evaluation[which] * n))
    return np.concatenate([np.ones(k), np.zeros(n - k)])


def unpaired_from_counts(arms: dict, reference: str, which: str = "sampled") -> dict:
    """Per arm: its ``which`` ("sampled" or "greedy") success after training minus ``reference``'s, per
    common seed and pooled, from the counts alone (``unpaired_difference``), for evaluations that did not
    record their episodes."""
    ref = arms[reference]["seeds"]
    out = {}
    for name, arm in sorted(arms.items()):
        if name == reference:
            continue
        pairs = {}
        for seed, run in arm["seeds"].items():
            other = ref.get(seed)
            if other is None or run["evals"][-1]["epoch"] == 0 or other["evals"][-1]["epoch"] == 0:
                continue
            a, b = _counted_outcomes(run["evals"][-1], which), _counted_outcomes(other["evals"][-1], which)
            if a is not None and b is not None:
                pairs[seed] = (a, b)
        out[name] = ({"per_seed": {str(s): unpaired_difference([p]) for s, p in sorted(pairs.items(), key=str)},
                      "pooled": unpaired_difference(list(pairs.values()))} if pairs else None)
    return out


def unpaired_difference(pairs: list, n_boot: int = 4000, seed: int = 0) -> dict:
    """``paired_difference`` for outcome vectors that do not pair (evaluations written before their sampled
    episodes were recorded: only the counts are known): seeds are resampled, then each arm's episodes with
    its own draw. Wider than the paired interval wherever the arms' episodes are correlated."""
    import numpy as np

    rng = np.random.default_rng(seed)
    point = float(np.mean([a.mean() - b.mean() for a, b in pairs]))
    boot = np.empty(n_boot)
    for i in range(n_boot):
        picked = rng.integers(0, len(pairs), size=len(pairs))
        boot[i] = np.mean([pairs[k][0][rng.integers(0, len(pairs[k][0]), len(pairs[k][0]))].mean()
                           - pairs[k][1][rng.integers(0, len(pairs[k][1]), len(pairs[k][1]))].mean() for k in picked])
    lo, hi = np.percentile(boot, [2.5, 97.5])
    return {"diff": point, "ci95": [float(lo), float(hi)], "seeds": len(pairs),
            "episodes": int(sum(len(a) for a, _ in pairs)), "unpaired": True}


def paired_difference(pairs: list, n_boot: int = 4000, seed: int = 0) -> dict:
    """Mean of (a - b) over the episodes of every (a, b) pair of outcome vectors (one pair per seed), with a
    two-level paired bootstrap 95% interval: seeds are resampled, then each drawn seed's episodes, with one
    index draw shared by a and b. Resampling the seeds keeps their spread (often the larger one) in the
    interval; with one seed it is the episodes' interval alone."""
    import numpy as np

    rng = np.random.default_rng(seed)
    diffs = [a - b for a, b in pairs]
    point = float(np.mean([d.mean() for d in diffs]))
    boot = np.empty(n_boot)
    for i in range(n_boot):
        picked = rng.integers(0, len(diffs), size=len(diffs))
        boot[i] = np.mean([diffs[k][rng.integers(0, len(diffs[k]), size=len(diffs[k]))].mean() for k in picked])
    lo, hi = np.percentile(boot, [2.5, 97.5])
    return {"diff": point, "ci95": [float(lo), float(hi)], "seeds": len(diffs),
            "episodes": int(sum(len(d) for d in diffs))}


def paired(arms: dict, reference: str, key: str = "outcomes") -> dict:
    """Per arm: its greedy (``key="sampled_outcomes"``: sampled) difference to ``reference`` at the last
    evaluation and to the base (epoch 0), per common seed and pooled; only seeds whose evaluations used the
    same states and episode count. The sampled episodes pair because every run of a seed samples them with
    the same key."""
    if reference not in arms:
        raise SystemExit(f"--paired-against: no arm {reference!r}; arms: {sorted(arms)}")
    ref = arms[reference]["seeds"]
    out = {}
    for name, arm in sorted(arms.items()):
        row = {"vs_base": {}, "vs_reference": {}}
        for seed, run in sorted(arm["seeds"].items(), key=lambda kv: str(kv[0])):
            last, first = _final_outcomes(run, key), _outcomes(run["evals"][0], key)
            if last is None or first is None or run["evals"][0]["epoch"] != 0 or len(last) != len(first):
                continue
            row["vs_base"][seed] = (last, first)
            other = ref.get(seed)
            if name != reference and other is not None:
                o = _final_outcomes(other, key)
                same = other["evals"][-1]["states"] == run["evals"][-1]["states"]
                if o is not None and same and len(o) == len(last):
                    row["vs_reference"][seed] = (last, o)
        out[name] = {key: ({"per_seed": {str(s): paired_difference([p]) for s, p in d.items()},
                            "pooled": paired_difference(list(d.values()))} if d else None)
                     for key, d in row.items()}
    return out


def _cell(entry) -> str:
    """A difference's table cell: pooled mean [95% CI] (per seed), in points."""
    if entry is None:
        return "-"
    per = ", ".join(f"{100 * v['diff']:+.1f}" for v in entry["per_seed"].values())
    p = entry["pooled"]
    return f"{100 * p['diff']:+.1f} [{100 * p['ci95'][0]:+.1f}, {100 * p['ci95'][1]:+.1f}] ({per})"


def paired_markdown(table: dict, reference: str, what: str = "greedy") -> str:
    lines = [f"| arm | {what} minus the base, mean over seeds [paired 95% CI] (per seed) | {what} minus {reference}, "
             "mean over seeds [paired 95% CI] (per seed) |", "| --- | --- | --- |"]
    for name, row in table.items():
        lines.append(f"| {name} | {_cell(row['vs_base'])} | {_cell(row['vs_reference'])} |")
    return "\n".join(lines)


def markdown(arms: dict) -> str:
    lines = ["| arm | suite | reward | seeds | epochs | base greedy (mean; per seed) | greedy after (mean; per seed) | "
             "base sampled (mean) | sampled after (mean) | seeds with CI above / below their base's |",
             "| --- | --- | --- | ---: | --- | ---: | --- | ---: | ---: | --- |"]
    for name, a in sorted(arms.items()):
        per = ", ".join(f"{100 * g:.1f}" for g in a["greedy_per_seed"])
        samp = f"{100 * a['sampled_mean']:.1f}%" if "sampled_mean" in a else "-"
        bs = f"{100 * a['base_sampled']:.1f}%" if a.get("base_sampled") is not None else "-"
        base = ", ".join(f"{100 * g:.1f}" for g in a["base_greedy_per_seed"])
        lines.append(f"| {name} | {a['suite']} | {a['mode']} | {a['n_seeds']} | {sorted(set(a['last_epoch']))} | "
                     f"{100 * a['base_greedy']:.1f}% ({base}) | {100 * a['greedy_mean']:.1f}% ({per}) | {bs} | {samp} | "
                     f"{a['seeds_above_base_ci']} / {a['seeds_below_base_ci']} of {a['n_seeds']} |")
    return "\n".join(lines)


def figure(arms: dict, suite: str, path: str) -> None:
    from t2vla_jax.plots import subplots

    panels = [("greedy", "greedy success (%)"), ("sampled", "sampled success (%)")] + [(k, k) for k in CURVES]
    fig, axes = subplots(2, 4, figsize=(17, 7.5))
    axes = axes.ravel()
    for i, (name, a) in enumerate(sorted((n, a) for n, a in arms.items() if a["suite"] == suite)):
        colour = f"C{i}"
        for j, run in enumerate(a["seeds"].values()):
            lab = name if j == 0 else None
            for ax, key in zip(axes[:2], ("greedy", "sampled")):
                pts = [e for e in run["evals"] if key in e]
                if pts:
                    ax.errorbar([e["epoch"] for e in pts], [100 * e[key] for e in pts],
                                yerr=[[100 * (e[key] - e[key + "_ci95"][0]) for e in pts],
                                      [100 * (e[key + "_ci95"][1] - e[key]) for e in pts]],
                                color=colour, marker="o", capsize=2, alpha=0.8, label=lab)
            for ax, key in zip(axes[2:], CURVES):
                ys = run["curves"].get(key) or []
                if ys and all(y is not None for y in ys):
                    ax.plot(range(1, len(ys) + 1), ys, color=colour, lw=1, alpha=0.8, label=lab)
    for ax, (_, title) in zip(axes, panels):
        ax.set_title(title)
        ax.set_xlabel("epoch")
    axes[0].legend(fontsize=7)
    fig.suptitle(f"test-time RL arms on {suite} (each line one seed; bars: Wilson 95% CI)")
    fig.tight_layout()
    fig.savefig(path, dpi=80)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("root")
    p.add_argument("--out-json", default=None)
    p.add_argument("--figure-dir", default=None)
    p.add_argument("--paired-against", default=None, metavar="ARM",
                   help="an arm (label without _s<seed>) to compare every other arm with, episode by episode")
    args = p.parse_args(argv)
    runs = {}
    for folder in sorted(glob.glob(os.path.join(args.root, "*", ""))):
        run = load_run(folder)
        if run is not None:
            runs[os.path.basename(os.path.dirname(folder))] = run
    if not runs:
        print(f"no run folder with evaluations under {args.root}", file=sys.stderr)
        return 2
    arms = summarize(runs)
    print(markdown(arms))
    table = sampled = unpaired = unpaired_greedy = None
    if args.paired_against:
        table = paired(arms, args.paired_against)
        sampled = paired(arms, args.paired_against, "sampled_outcomes")
        for what, t in (("greedy", table), ("sampled", sampled)):
            print()
            print(paired_markdown(t, args.paired_against, what))
        unpaired = unpaired_from_counts(arms, args.paired_against)
        unpaired_greedy = unpaired_from_counts(arms, args.paired_against, "greedy")
        print(f"\n| arm | greedy minus {args.paired_against}, from the counts (unpaired), mean over seeds [95% CI] "
              f"(per seed) | sampled, the same |\n| --- | --- | --- |")
        for name, entry in unpaired.items():
            print(f"| {name} | {_cell(unpaired_greedy[name])} | {_cell(entry)} |")
    if args.out_json:
        with open(args.out_json, "w") as f:
            json.dump({"arms": {k: {kk: vv for kk, vv in v.items() if kk != "seeds"} for k, v in arms.items()},
                       "runs": runs, "paired": table, "paired_sampled": sampled,
                       "unpaired_sampled": unpaired, "unpaired_greedy": unpaired_greedy,
                       "paired_against": args.paired_against}, f, indent=1)
    if args.figure_dir:
        os.makedirs(args.figure_dir, exist_ok=True)
        for suite in sorted({a["suite"] for a in arms.values()}):
            figure(arms, suite, os.path.join(args.figure_dir, f"arms_{suite}.png"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
