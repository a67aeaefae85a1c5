"""Print the path of the base, among the given calibrated ones, whose evaluated success is inside its
target band (the highest such), else the one closest to the band. Used to choose which spatial
discrete base the T²VLA and oracle runs start from; each candidate is a `checkpoint.save_policy` folder
holding the eval.json and meta that `t2vla_jax.calibrate` writes.

    python scripts/gpu/pick_base.py bases/spatial_discrete_full runs/calib/spatial/spatial_discrete_full
"""
import json
import os
import sys


def score(path):
    with open(os.path.join(path, "eval.json")) as f:
        success = json.load(f)["overall"]["rate"]
    with open(os.path.join(path, "calibration.json")) as f:
        lo, hi = json.load(f)["band"]
    distance = max(lo - success, success - hi, 0.0)
    return (-distance, success)


candidates = [p for p in sys.argv[1:] if os.path.exists(os.path.join(p, "eval.json"))]
if not candidates:
    sys.exit("no candidate base has an eval.json")
scores = {p: score(p) for p in candidates}
for p, (neg_distance, success) in scores.items():
    print(f"{p}: success {success:.3f}, {-neg_distance:.3f} outside the band", file=sys.stderr)
print(max(candidates, key=scores.get))
