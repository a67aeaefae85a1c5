"""Write the greedy success of shipped bases on both sets of initial states into ``bases/bases.json``.

    python -m experiments.record_base_sets MEASUREMENT.json [...] [--index bases/bases.json] [--commit SHA]

Reads what ``python -m experiments.measure_bases`` wrote; each base's entry gets a ``selection`` and an
``evaluation`` record (rate, Wilson 95% interval, episodes, device, date, commit of the measurement).
"""

from __future__ import annotations

import argparse
import json
import os


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("measurements", nargs="+")
    p.add_argument("--index", default="bases/bases.json")
    p.add_argument("--commit", default=None, help="the commit the measurement ran on")
    args = p.parse_args(argv)
    with open(args.index) as f:
        index = json.load(f)
    done = []
    for path in args.measurements:
        with open(path) as f:
            m = json.load(f)
        for row in m["rows"]:
            name = os.path.basename(os.path.normpath(row["base"]))  # <suite>_<regime>
            suite, regime = name.split("_", 1)
            if suite not in index or regime not in index[suite]:
                raise SystemExit(f"{path}: {name} is not in {args.index}")
            for states in ("selection", "evaluation"):
                r = row[states]
                index[suite][regime][states] = {
                    "success": r["rate"], "ci95": r["ci95"], "episodes": r["episodes"], "decode": row["decode"],
                    "execute": row["execute"], "device": m["device"], "date": m["date"], "commit": args.commit,
                    "source": path}
            done.append(name)
    with open(args.index, "w") as f:
        json.dump(index, f, indent=1)
    print(f"recorded both state sets of {len(done)} bases: {', '.join(sorted(done))}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
