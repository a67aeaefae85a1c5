"""MJX manipulation suites mirroring LIBERO."""

from t2vla_jax import _platform  # noqa: F401  (must come first: sets up the JAX CPU client)
