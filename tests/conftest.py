"""Test set-up. Importing t2vla_jax first applies the jaxlib 0.10.x CPU-deadlock workaround before any
test touches JAX (see t2vla_jax/_platform.py); pytest-timeout (pyproject) turns a hang into a failure."""

import os

import t2vla_jax  # noqa: F401  (must precede any JAX use)
from hypothesis import HealthCheck, settings

settings.register_profile(
    "ci", max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True
)
settings.register_profile("dev", max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
