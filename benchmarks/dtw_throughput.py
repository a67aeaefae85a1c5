"""DTW throughput: DP cells per second (pairs x M x T / seconds) of our wavefront against peers.

Usage (defaults = the shapes of docs/PERFORMANCE.md):
    python benchmarks/dtw_throughput.py                       # CPU: ours + dtaidistance + tslearn
    python benchmarks/dtw_throughput.py --unroll 1 4 16       # sweep the scan unroll factor
    python benchmarks/dtw_throughput.py --shapes 64x50x50 --repeats 3 --json out.json   # smoke size

Timing: one warm-up call (compilation excluded and reported separately), then the median of --repeats
runs, each a call with ``block_until_ready`` on the next of --input-sets device-resident input sets (so
that no run finds its inputs in the cache). Inputs are uniform
random in [0, 1]^7 (min-max-normalised actions live there), float32, every pair at full length. Peers run
in float64 on the host: dtaidistance's C per-pair loop (one core), its OpenMP ``distance_matrix`` (all
cores; it computes all pairs of a set of n series, so it is timed on n series with n(n-1)/2 >= pairs and
credited n(n-1)/2 x M x T cells), and tslearn's ``dtw_path_from_metric`` (numba, Euclidean cost) on a
subset of pairs. Every peer's values are checked against ours.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import t2vla_jax  # noqa: E402,F401  (JAX set-up first)
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from t2vla_jax.dtw import auto_chunk, dtw_distance, resolve_unroll  # noqa: E402


def _median_time(fn, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def bench_ours(a, b, unroll, repeats, batch_size=None, n_sets=4, seed=0):
    """Times our DTW; each timed call reads a different one of ``n_sets`` input sets (set 0 is (a, b)),
    so that repeated calls do not find their inputs already in the cache."""
    la = jnp.full((a.shape[0],), a.shape[1], jnp.int32)
    lb = jnp.full((b.shape[0],), b.shape[1], jnp.int32)
    per_pair = lambda x, y, lx, ly: dtw_distance(x, y, lx, ly, unroll=unroll)  # noqa: E731
    if batch_size:
        fn = jax.jit(lambda *xs: jax.lax.map(lambda x: per_pair(*x), xs, batch_size=batch_size))
    else:
        fn = jax.jit(jax.vmap(per_pair))
    rng = np.random.default_rng(seed + 1)
    sets = [(jax.device_put(a), jax.device_put(b))] + [
        (jax.device_put(rng.random(a.shape, dtype=np.float32)), jax.device_put(rng.random(b.shape, dtype=np.float32)))
        for _ in range(n_sets - 1)]
    t0 = time.perf_counter()
    out = fn(*sets[0], la, lb).block_until_ready()
    compile_s = time.perf_counter() - t0
    for s in sets[1:]:
        fn(*s, la, lb).block_until_ready()
    calls = iter(range(10**9))
    sec = _median_time(lambda: fn(*sets[next(calls) % n_sets], la, lb).block_until_ready(), repeats)
    return np.asarray(out, np.float64), sec, compile_s


def bench_dtaidistance(a64, b64, repeats, check, n_pairs_loop):
    from dtaidistance import dtw_ndim

    rows = {}
    k = min(n_pairs_loop, a64.shape[0])
    cells = k * a64.shape[1] * b64.shape[1]

    def loop():
        return [dtw_ndim.distance(a64[i], b64[i], inner_dist="euclidean", use_c=True) for i in range(k)]

    vals = np.array(loop())
    sec = _median_time(loop, repeats)
    rows["dtaidistance C, per-pair loop (1 core)"] = (cells / sec, _rel_err(vals, check[:k]))
    # OpenMP distance_matrix over n series of the same shapes (a's first rows then b's).
    n_pairs = a64.shape[0]
    n = int(np.ceil((1 + np.sqrt(1 + 8 * n_pairs)) / 2))
    series = np.concatenate([a64, b64])[:n]
    mat_cells = n * (n - 1) // 2 * a64.shape[1] * a64.shape[1]
    run = lambda: dtw_ndim.distance_matrix(series, parallel=True, use_c=True, inner_dist="euclidean")  # noqa: E731
    mat = run()
    sec = _median_time(run, repeats)
    # Check a few of its entries against the float64 reference through the per-pair C path.
    i, j = 0, 1
    ref = dtw_ndim.distance(series[i], series[j], inner_dist="euclidean", use_c=True)
    rows[f"dtaidistance C, distance_matrix OpenMP ({os.cpu_count()} cores)"] = (
        mat_cells / sec, abs(mat[i, j] - ref) / abs(ref))
    return rows


def bench_tslearn(a64, b64, repeats, check, n_pairs):
    from tslearn.metrics import dtw_path_from_metric

    k = min(n_pairs, a64.shape[0])
    run = lambda: np.array([dtw_path_from_metric(a64[i], b64[i], metric="euclidean")[1] for i in range(k)])  # noqa: E731
    vals = run()
    sec = _median_time(run, max(1, repeats))
    return {f"tslearn dtw_path_from_metric (numba, {k} pairs)": (k * a64.shape[1] * b64.shape[1] / sec,
                                                                  _rel_err(vals, check[:k]))}


def _rel_err(x, ref):
    return float(np.max(np.abs(np.asarray(x) - ref) / np.maximum(np.abs(ref), 1e-12)))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--shapes", nargs="+", default=["768x200x200", "768x500x500", "8192x200x200"],
                   help="PAIRSxMxT (d is --dim)")
    p.add_argument("--dim", type=int, default=7)
    p.add_argument("--unroll", nargs="+", default=["auto"], help="scan unroll factors, or auto (2 CPU, 32 GPU)")
    p.add_argument("--batch-size", default="auto",
                   help="pairs per lax.map chunk: an int, 0 for one vmap, or auto (dtw.auto_chunk)")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--input-sets", type=int, default=4, help="rotate timed calls over this many inputs")
    p.add_argument("--no-peers", action="store_true", help="skip dtaidistance and tslearn")
    p.add_argument("--peer-pairs", type=int, default=768, help="pairs for the dtaidistance loop")
    p.add_argument("--tslearn-pairs", type=int, default=32)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", default=None, help="write all rows here")
    args = p.parse_args(argv)

    dev = jax.devices()[0]
    print(f"# jax {jax.__version__} on {dev.platform}: {getattr(dev, 'device_kind', '')}; "
          f"host {platform.processor() or platform.machine()}, {os.cpu_count()} cores; seed {args.seed}")
    rows = []
    for shape in args.shapes:
        n_pairs, m, t = (int(x) for x in shape.lower().split("x"))
        chunk = args.batch_size
        chunk = (auto_chunk(max(m, t)) or 0) if chunk == "auto" else int(chunk)
        rng = np.random.default_rng(args.seed)
        a = rng.random((n_pairs, m, args.dim), dtype=np.float32)
        b = rng.random((n_pairs, t, args.dim), dtype=np.float32)
        cells = n_pairs * m * t
        check = None
        for unroll in (resolve_unroll(u) for u in args.unroll):
            vals, sec, comp = bench_ours(a, b, unroll, args.repeats, chunk or None, args.input_sets,
                                         args.seed)
            check = vals if check is None else check
            rows.append(dict(shape=shape, impl=f"t2vla_jax wavefront (unroll={unroll}"
                             + (f", chunks of {chunk})" if chunk else ", one vmap)"),
                             device=dev.platform, cells_per_s=cells / sec, seconds=sec, compile_s=comp,
                             max_rel_err=_rel_err(vals, check)))
        if not args.no_peers:
            a64, b64 = a.astype(np.float64), b.astype(np.float64)
            peers = {}
            try:
                peers.update(bench_dtaidistance(a64, b64, args.repeats, check, args.peer_pairs))
            except ImportError:
                print("# dtaidistance not installed (pip install -e '.[bench]'): skipped")
            try:
                peers.update(bench_tslearn(a64, b64, 1, check, args.tslearn_pairs))
            except ImportError:
                print("# tslearn not installed (pip install -e '.[bench]'): skipped")
            for name, (rate, err) in peers.items():
                rows.append(dict(shape=shape, impl=name, device="cpu", cells_per_s=rate, seconds=None,
                                 compile_s=None, max_rel_err=err))
    print(f"\n{'shape':>14} | {'implementation':<52} | {'cells/s':>9} | {'compile s':>9} | max rel diff vs ours")
    for r in rows:
        comp = f"{r['compile_s']:.2f}" if r["compile_s"] is not None else "-"
        print(f"{r['shape']:>14} | {r['impl']:<52} | {r['cells_per_s']:9.2e} | {comp:>9} | {r['max_rel_err']:.1e}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"jax": jax.__version__, "device": str(dev), "rows": rows}, f, indent=1)
    bad = [r for r in rows if r["max_rel_err"] > 1e-4]
    if bad:
        print(f"ERROR: {len(bad)} implementation(s) disagree with ours by more than 1e-4", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
