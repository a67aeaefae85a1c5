import os
import subprocess
import sys

import jax

from t2vla_jax import _platform


def test_workaround_applied_exactly_where_needed():
    v = _platform._version_tuple(__import__("importlib.metadata").metadata.version("jaxlib"))
    affected = (0, 10, 0) <= v < (0, 11, 1) and jax.default_backend() == "cpu"
    if os.environ.get("T2VLA_NO_CPU_WORKAROUND") == "1":
        affected = False
    assert (_platform.status == "applied") == affected, _platform.status


def test_affinity_restored_and_backend_single_threaded_in_fresh_process():
    code = (
        "import os; before = os.sched_getaffinity(0);"
        "import t2vla_jax; from t2vla_jax import _platform;"
        "assert os.sched_getaffinity(0) == before, 'affinity not restored';"
        # every thread XLA started while pinned gets the full CPU set back, not only the main thread
        "import jax, jax.numpy as jnp; (jnp.ones((64, 64)) @ jnp.ones((64, 64))).block_until_ready();"
        "tids = [int(t) for t in os.listdir('/proc/self/task')];"
        "bad = [t for t in tids if os.sched_getaffinity(t) != before];"
        "assert not bad, f'threads still pinned: {len(bad)} of {len(tids)}';"
        "print(_platform.status)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() in ("applied",) or out.stdout.startswith("not-needed")


def test_importing_after_jax_init_warns_instead_of_pinning():
    code = (
        "import warnings, jax; jax.devices();"
        "from t2vla_jax import _platform as p;"
        "print(p.status)"
    )
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-W", "always", "-c", code], capture_output=True, text=True,
                         timeout=120, env=env)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() in ("too-late",) or out.stdout.startswith("not-needed")


def test_version_parsing():
    assert _platform._version_tuple("0.10.2") == (0, 10, 2)
    assert _platform._version_tuple("0.11.0rc1") == (0, 11, 0)
    assert _platform._version_tuple("0.11") == (0, 11)


def test_starting_prints_no_warp_absent_lines():
    """mujoco.mjx prints two lines on import when the optional warp package is absent; a start through
    t2vla_jax and the env module prints neither (and the module still loads)."""
    code = "import t2vla_jax.train; import envs.env; from envs.env import make_suite; print('loaded')"
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, env=env)
    assert out.returncode == 0, out.stderr
    assert "loaded" in out.stdout
    assert "Failed to import" not in out.stdout + out.stderr, out.stdout + out.stderr


def test_only_the_warp_absent_lines_are_dropped():
    text = ("Failed to import warp: No module named 'warp'\n"
            "Failed to import mujoco_warp: No module named 'warp'\n"
            "Failed to import warp: CUDA driver initialization failed\n"
            "something else\n")
    assert _platform.drop_warp_absent(text) == "Failed to import warp: CUDA driver initialization failed\nsomething else\n"
