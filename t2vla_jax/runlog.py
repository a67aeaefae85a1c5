"""A run folder's logs: JSON-lines metrics (flushed every line, so nothing is lost on a kill) and
TensorBoard events (tensorboardX; skipped with a warning if it is not installed)."""

from __future__ import annotations

import json
import os
import warnings


def _jsonable(v):
    try:
        return float(v) if not isinstance(v, (str, bool, int, list, dict, type(None))) else v
    except (TypeError, ValueError):
        return str(v)


class MetricsLog:
    def __init__(self, path: str, tb_dir: str | None = None, keep_until: int | None = None, key: str = "epoch"):
        """``keep_until``: on resume, drop the lines whose ``key`` is >= it (they are recomputed)."""
        self.path = path
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        if keep_until is not None and os.path.exists(path):
            rows = [r for r in read_jsonl(path) if r.get(key, -1) < keep_until]
            with open(path, "w") as f:
                for r in rows:
                    f.write(json.dumps(r) + "\n")
        elif keep_until is None and os.path.exists(path):
            os.remove(path)
        self._f = open(path, "a")
        self._tb = None
        if tb_dir is not None:
            try:
                from tensorboardX import SummaryWriter

                self._tb = SummaryWriter(tb_dir, flush_secs=10)
            except Exception as e:  # pragma: no cover - depends on the machine
                warnings.warn(f"TensorBoard events disabled ({e})", stacklevel=2)

    def write(self, row: dict, step: int | None = None, prefix: str = "") -> None:
        row = {k: _jsonable(v) for k, v in row.items()}
        self._f.write(json.dumps(row) + "\n")
        self._f.flush()
        if self._tb is not None and step is not None:
            for k, v in row.items():
                if isinstance(v, (int, float)) and not isinstance(v, bool):
                    self._tb.add_scalar(f"{prefix}{k}", v, step)

    def close(self) -> None:
        self._f.close()
        if self._tb is not None:
            self._tb.close()


def read_jsonl(path: str) -> list[dict]:
    if not os.path.exists(path):
        return []
    out = []
    with open(path) as f:
        for line in f:
            line = line.strip()
            if line:
                try:
                    out.append(json.loads(line))
                except json.JSONDecodeError:  # a line cut by a kill
                    break
    return out


ROLLOUTS_DIR = "rollouts"


def write_rollouts(run_dir: str, epoch: int, columns: dict) -> str:
    """One epoch's per-rollout record, ``<run_dir>/rollouts/epoch_NNNN.npz`` (numpy arrays, one row per
    rollout; ``chunk_logp`` has one column per chunk, nan past the effective horizon)."""
    import numpy as np

    path = os.path.join(run_dir, ROLLOUTS_DIR, f"epoch_{epoch:04d}.npz")
    os.makedirs(os.path.dirname(path), exist_ok=True)
    cols = {k: np.asarray(v) for k, v in columns.items()}
    cols["epoch"] = np.full(len(cols["task"]), epoch, np.int32)
    tmp = path + ".tmp.npz"
    np.savez_compressed(tmp, **cols)
    os.replace(tmp, path)  # a kill leaves the previous epochs' files whole
    return path


def read_rollouts(run_dir: str, as_frame: bool = False):
    """Every epoch's record of a run folder concatenated: a dict of arrays, or (``as_frame``, pandas
    installed) a DataFrame with one row per rollout and ``chunk_logp`` as one array per row::

        df = read_rollouts("runs/x", as_frame=True)
    """
    import glob

    import numpy as np

    files = sorted(glob.glob(os.path.join(run_dir, ROLLOUTS_DIR, "epoch_*.npz")))
    files = [f for f in files if not f.endswith(".tmp.npz")]
    if not files:
        raise FileNotFoundError(f"no per-rollout records in {os.path.join(run_dir, ROLLOUTS_DIR)} "
                                f"(run with ttrl.record_rollouts=true)")
    parts = [dict(np.load(f)) for f in files]
    width = max(p["chunk_logp"].shape[1] for p in parts)
    for p in parts:  # runs whose epochs differ in chunks (never, today) would still concatenate
        pad = width - p["chunk_logp"].shape[1]
        p["chunk_logp"] = np.pad(p["chunk_logp"], ((0, 0), (0, pad)), constant_values=np.nan)
    cols = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    # ``group`` numbers the groups of one epoch; ``group_uid`` tells every (epoch, group) apart
    cols["group_uid"] = cols["epoch"].astype(np.int64) * (int(cols["group"].max()) + 1) + cols["group"]
    if not as_frame:
        return cols
    import pandas as pd

    chunk = cols.pop("chunk_logp")
    df = pd.DataFrame(cols)
    df["chunk_logp"] = list(chunk)
    return df
