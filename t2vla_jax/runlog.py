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
