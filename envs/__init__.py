"""MJX manipulation suites mirroring LIBERO."""

from t2vla_jax import _platform  # must come first: sets up the JAX CPU client

_platform.import_mjx()  # before envs.* imports mujoco.mjx: without the warp-absent lines

_PUBLIC = ("make_suite", "observation_spec", "ManipulationEnv")


def __getattr__(name):  # ``envs.make_suite`` without importing the env module (MJX, MuJoCo) before it is used
    if name in _PUBLIC:
        from envs import env

        return getattr(env, name)
    raise AttributeError(f"module 'envs' has no attribute {name!r}")
