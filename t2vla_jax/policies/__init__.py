"""VLA policies behind one protocol (``base.Policy``); the trainer depends on nothing else."""

from t2vla_jax.policies.base import Policy, SampleAux  # noqa: F401
