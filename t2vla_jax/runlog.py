"""A run folder's logs: JSON-lines metrics (flushed every line, so nothing is lost on a kill), TensorBoard
events (tensorboardX; skipped with a warning if it is not installed), the per-rollout record, and
``TTRLRecord``, which writes all a ttrl run keeps per epoch and at its end."""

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
            self._tb = None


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


class TTRLRecord:
    """Everything a ttrl run writes per epoch and at its end, in one place: ``metrics.jsonl`` and the
    TensorBoard events (the rows are kept in memory too, so the curves are not re-read from the file), the
    per-rollout record (``ttrl.record_rollouts``), the rollouts' trajectory plots of the first and last
    epoch, the early rollouts' confidence-vs-success scatter, and at the end ``plots/learning_curves.png``
    and ``result.json``. ``start`` is the epoch a resumed run continues from (0: from the base policy)."""

    SCATTER_EPOCHS = 5  # the (near-)base policy's rollouts make the confidence-vs-success scatter

    def __init__(self, cfg, start: int):
        self.cfg, self.start = cfg, start
        self.plot_dir = os.path.join(cfg.run_dir, "plots")
        os.makedirs(self.plot_dir, exist_ok=True)
        path = os.path.join(cfg.run_dir, "metrics.jsonl")
        # on resume the rows up to the checkpoint stay; from the base policy every row is recomputed
        self.log = MetricsLog(path, os.path.join(cfg.run_dir, "tb", "ttrl"),
                              keep_until=(start + 1 if start else 0) if cfg.resume else None)
        self.rows = [r for r in read_jsonl(path) if "reward" in r] if start else []
        self.scatter = {"confidence": [], "success": []}
        self.first_epoch_s = None

    def evaluation(self, entry: dict) -> None:
        row = {"epoch": entry["epoch"], "eval_success": entry["success"]}
        if entry.get("sampled") is not None:
            row["eval_sampled_success"] = entry["sampled"]
        self.log.write(row, step=entry["epoch"], prefix="eval/")

    def epoch(self, epoch: int, metrics: dict, extras: dict, seconds: float) -> None:
        """Epoch ``epoch`` (1-based) has run: its metrics row and, where due, its rollouts' files."""
        import jax
        import numpy as np

        from t2vla_jax import plots

        if self.first_epoch_s is None:
            self.first_epoch_s = seconds
        if self.cfg.ttrl.record_rollouts:
            write_rollouts(self.cfg.run_dir, epoch, jax.device_get(extras["rollouts"]))
        row = {"epoch": epoch, **{k: float(v) for k, v in metrics.items() if k != "finite"}, "epoch_s": seconds}
        self.log.write(row, step=epoch, prefix="train/")
        self.rows.append(row)
        if epoch == self.start + 1 or epoch == self.cfg.ttrl.epochs:
            ex = jax.device_get(extras)
            plots.trajectory_projection(ex["actions"], ex["length"], ex["task_id"], ex["success"],
                                        ex["expert_index"], ex["expert_present"],
                                        os.path.join(self.plot_dir, f"trajectories_epoch_{epoch:04d}.png"))
        if epoch <= self.start + self.SCATTER_EPOCHS:
            self.scatter["confidence"] += np.asarray(extras["confidence"]).tolist()
            self.scatter["success"] += np.asarray(extras["success"]).tolist()
            with open(os.path.join(self.cfg.run_dir, "confidence_vs_success.json"), "w") as f:
                json.dump({"r": plots.pearson_r(self.scatter["confidence"], self.scatter["success"]),
                           "epochs": [self.start + 1, epoch], **self.scatter}, f)

    def close(self) -> None:
        self.log.close()

    def finish(self, evals: list[dict]) -> tuple[dict, float]:
        """The learning curves, the scatter's plot and ``result.json`` (after ``close``); returns (result, r)."""
        import numpy as np

        from t2vla_jax import plots

        plots.learning_curves(self.rows, evals, os.path.join(self.plot_dir, "learning_curves.png"))
        r = float("nan")
        if self.scatter["confidence"]:
            r = plots.confidence_scatter(self.scatter["confidence"], self.scatter["success"],
                                         os.path.join(self.plot_dir, "confidence_vs_success.png"), "early rollouts:")
        result = {"before": evals[0] if evals else None, "after": evals[-1] if evals else None,
                  "confidence_success_r": r, "first_epoch_s": self.first_epoch_s, "epochs": self.cfg.ttrl.epochs,
                  "mode": self.cfg.reward.mode}
        with open(os.path.join(self.cfg.run_dir, "result.json"), "w") as f:  # an undefined r is null, not NaN
            json.dump({k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in result.items()},
                      f, indent=1)
        return result, r
