"""Process-wide JAX set-up that must run before any JAX backend exists.

The one thing here is the workaround for the jaxlib 0.10.x CPU deadlock (see the project notes,
``jax-cpu-deadlock.md``): batched LAPACK kernels (MJX's Cholesky factorisations) split a large batch into
chunks scheduled on the same intra-op pool they run on and then block on them; on a 2-thread pool two
concurrent factorisations wait on each other forever. Creating the CPU client while the process is pinned to
one CPU gives the pool a single thread, which cannot deadlock; the affinity is restored afterwards so
compilation still uses every core.

Every entry point goes through this module because ``t2vla_jax/__init__.py`` and ``envs/__init__.py``
import it first. It acts only where it is needed: on CPU, with an affected jaxlib (0.10.0 <= v < 0.11.1),
and only if no backend has been initialised yet.

``import_mjx`` imports ``mujoco.mjx`` without the two lines its Warp back end prints when the optional
``warp`` package is absent (``envs/__init__.py`` calls it, so every start is quiet).
"""

from __future__ import annotations

import importlib.metadata
import os
import sys
import warnings

_AFFECTED = ((0, 10, 0), (0, 11, 1))  # [first affected, first fixed)
_GPU_PLUGINS = ("jax-cuda12-plugin", "jax-cuda13-plugin", "jax-rocm60-plugin", "jax-rocm7-plugin")

# What happened, for diagnostics and tests: "applied", "not-needed: <why>" or "too-late".
status: str = "not-run"


def _version_tuple(v: str) -> tuple[int, ...]:
    import re

    return tuple(int(re.match(r"\d*", part).group() or 0) for part in v.split(".")[:3])


def _will_run_on_cpu() -> bool:
    platforms = os.environ.get("JAX_PLATFORMS", "").strip().lower()
    if platforms:
        return platforms.split(",")[0] == "cpu"
    for name in _GPU_PLUGINS:
        try:
            importlib.metadata.version(name)
            return False
        except importlib.metadata.PackageNotFoundError:
            pass
    return True


def _backends_initialised() -> bool:
    try:
        from jax._src import xla_bridge

        return bool(getattr(xla_bridge, "_backends", {}))
    except Exception:  # private API moved: assume not initialised, the pinning is harmless then
        return False


def apply_cpu_deadlock_workaround() -> str:
    """Give XLA's CPU intra-op pool one thread on affected jaxlib versions. Idempotent."""
    global status
    if status == "applied":
        return status
    try:
        jaxlib_version = importlib.metadata.version("jaxlib")
    except importlib.metadata.PackageNotFoundError:
        status = "not-needed: jaxlib not installed"
        return status
    v = _version_tuple(jaxlib_version)
    if not (_AFFECTED[0] <= v < _AFFECTED[1]):
        status = f"not-needed: jaxlib {jaxlib_version} is not affected"
        return status
    if os.environ.get("T2VLA_NO_CPU_WORKAROUND") == "1":
        status = "not-needed: disabled by T2VLA_NO_CPU_WORKAROUND=1"
        return status
    if not _will_run_on_cpu():
        status = "not-needed: a GPU backend is installed or selected"
        return status
    if not hasattr(os, "sched_getaffinity"):
        status = "not-needed: no CPU affinity control on this OS"
        return status
    import jax

    if _backends_initialised():
        status = "too-late"
        warnings.warn(
            "t2vla_jax was imported after a JAX backend was initialised, so the jaxlib 0.10.x CPU "
            "deadlock workaround could not be applied; import t2vla_jax (or envs) before using JAX.",
            RuntimeWarning,
            stacklevel=3,
        )
        return status
    cpus = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {min(cpus)})  # XLA sizes its intra-op pool from the affinity mask
    try:
        jax.devices()  # create the CPU client now, with a one-thread pool
    finally:
        os.sched_setaffinity(0, cpus)
        _unpin_threads(cpus)
    status = "applied"
    return status


def _unpin_threads(cpus) -> None:
    """Give every thread of the process its full CPU set back. Threads that XLA started while the process
    was pinned (the one-thread intra-op pool, PJRT's worker threads) inherited the single CPU and would
    keep it: then every process would execute on the same core, and two test workers (pytest-xdist) or a
    run beside its evaluation would share one core while the other idled. Their *number* is fixed at
    creation, which is what avoids the deadlock; where they run is not."""
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:  # no procfs: nothing to do
        return
    for tid in tids:
        try:
            os.sched_setaffinity(tid, cpus)
        except OSError:  # the thread ended meanwhile
            pass


# What mujoco/mjx/warp/__init__.py prints (a bare print, no logger or flag to turn it off) when the
# optional warp package is not installed; MJX then runs on JAX alone, as intended here.
_WARP_ABSENT = ("Failed to import warp: No module named 'warp'",
                "Failed to import mujoco_warp: No module named 'warp'")


def drop_warp_absent(text: str) -> str:
    """``text`` without the lines that only say the optional warp package is absent; every other line
    (a warp that is installed but fails, anything else printed) is kept."""
    return "".join(line for line in text.splitlines(keepends=True) if line.rstrip("\r\n") not in _WARP_ABSENT)


def import_mjx():
    """``mujoco.mjx``, imported with its standard output captured and passed on less the warp-absent lines.
    An import error propagates as usual."""
    if "mujoco.mjx" in sys.modules:
        return sys.modules["mujoco.mjx"]
    import contextlib
    import io

    out = io.StringIO()
    try:
        with contextlib.redirect_stdout(out):
            from mujoco import mjx
    finally:
        sys.stdout.write(drop_warp_absent(out.getvalue()))
    return mjx


apply_cpu_deadlock_workaround()
