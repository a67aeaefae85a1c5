"""MJX manipulation suites mirroring LIBERO."""

from t2vla_jax import _platform  # must come first: sets up the JAX CPU client

_platform.import_mjx()  # before envs.* imports mujoco.mjx: without the warp-absent lines
