"""Test set-up. Importing t2vla_jax first applies the jaxlib 0.10.x CPU-deadlock workaround before any
test touches JAX (see t2vla_jax/_platform.py); pytest-timeout (pyproject) turns a hang into a failure."""

import os
import shutil
import tempfile

import pytest
import t2vla_jax  # noqa: F401  (must precede any JAX use)
from hypothesis import HealthCheck, settings

# One persistent compilation cache per test session, shared by the xdist workers and new per session (so a
# test never meets a program compiled by other code): modules that build the same programs on the same tiny
# shapes (test_pipeline and test_pipeline_variants share their fixtures' demos, SFT, evaluator and epoch)
# compile each once. The controller makes it and removes it; workers inherit its path. T2VLA_TEST_CACHE=0
# turns it off. train.main's own cache setting honours JAX_COMPILATION_CACHE_DIR, so it stays here.
_CACHE_VAR = "T2VLA_TEST_SESSION_CACHE_DIR"


def pytest_configure(config):
    config.addinivalue_line(
        "markers", "integration: MJX rollouts, policies compiled and trained, notebooks and CLI runs (the slow tier)")
    if os.environ.get("T2VLA_TEST_CACHE") == "0":
        return
    if not hasattr(config, "workerinput") and _CACHE_VAR not in os.environ:
        os.environ[_CACHE_VAR] = tempfile.mkdtemp(prefix="t2vla_jax_test_xla_cache_")
        config._t2vla_cache_owner = True
    path = os.environ.get(_CACHE_VAR)
    if path:
        import jax

        os.environ["JAX_COMPILATION_CACHE_DIR"] = path
        jax.config.update("jax_compilation_cache_dir", path)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


# The integration tier: MJX rollouts, compiled and trained policies, notebooks and CLI runs. The rest is the core.
_INTEGRATION = {"test_pipeline.py", "test_envs.py", "test_resume.py", "test_policies.py", "test_notebooks_training.py",
                "test_notebooks.py", "test_pipeline_variants.py", "test_tools.py", "test_update_bandit.py",
                "test_flow_confidence.py"}


def pytest_collection_modifyitems(config, items):
    for item in items:  # the two tiers: `-m "not integration"` runs the core alone
        if item.path.name in _INTEGRATION:
            item.add_marker(pytest.mark.integration)


def pytest_unconfigure(config):
    if getattr(config, "_t2vla_cache_owner", False):
        shutil.rmtree(os.environ.pop(_CACHE_VAR), ignore_errors=True)


settings.register_profile(
    "ci", max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True
)
settings.register_profile("dev", max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
