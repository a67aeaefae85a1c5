"""t2vla-jax: confidence-driven test-time RL (T²VLA) for VLA policies, vectorised in JAX/MJX."""

from t2vla_jax import _platform  # noqa: F401  (must come first: sets up the JAX CPU client)

__version__ = "0.1.0"
