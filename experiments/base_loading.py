"""What the diagnosis scripts share (a base itself loads with ``t2vla_jax.bases.load_standalone``): the
tasks whose first plan step is pick_place, and one rule for "the gripper came down to an object"."""

# An object counts as lifted when raised this far; the gripper "reached" it when its origin came within
# REACH_XY_M of the object in xy while at most REACH_Z_M above it (fingers down at the object).
LIFT_M, REACH_XY_M, REACH_Z_M = 0.03, 0.015, 0.05


def low_xy_distance(ee, obj):
    """(T,) xy distance (m) from the gripper origin ``ee`` (T, 3) to an object ``obj`` (T, 3) at the steps
    where the gripper is low enough to grasp it (<= REACH_Z_M above it), +inf at the others."""
    import numpy as np

    xy = np.linalg.norm(ee[:, :2] - obj[:, :2], axis=-1)
    return np.where((ee[:, 2] - obj[:, 2]) <= REACH_Z_M, xy, np.inf)


def pick_place_tasks(env) -> list[int]:
    """Indices of the tasks whose first plan step is pick_place."""
    from envs.tasks import SKILLS

    skill = env.task_arrays["plan_skill"]
    return [t for t in range(env.n_tasks) if int(skill[t, 0]) == SKILLS.index("pick_place")]


def parse_base_args(doc: str, argv=None):
    """``--base``, ``--inits`` (1..50 fixed evaluation states per task) and ``--json``: what the per-episode
    diagnosis scripts take."""
    import argparse

    p = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--base", required=True, help="a policy folder written by calibrate or the sft stage")
    p.add_argument("--inits", type=int, default=20, help="fixed evaluation states per task (1..50)")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    if not 1 <= args.inits <= 50:
        p.error(f"--inits must be in 1..50, got {args.inits}")
    return args


def greedy_episodes(env, policy, params, stats, task_list, n_inits: int):
    """Greedy episodes of each task in ``task_list`` from its first ``n_inits`` fixed states (task-major):
    (tasks (N,) array, the rollout's records with ``qpos``, the free bodies' positions (N, T, n_movable, 3))."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from t2vla_jax.evaluate import n_chunks_for
    from t2vla_jax.rollout import rollout

    tasks = jnp.asarray(np.repeat(task_list, n_inits), jnp.int32)
    inits = jnp.asarray(np.tile(np.arange(n_inits), len(task_list)), jnp.int32)
    n_chunks = n_chunks_for(env, policy.horizon, None)

    @jax.jit
    def run(params):
        state = jax.vmap(env.reset_to)(jax.random.split(jax.random.PRNGKey(0), tasks.shape[0]), tasks, inits)
        _, rec = rollout(env, policy, params, stats, state, jax.random.PRNGKey(0), n_chunks=n_chunks,
                         greedy=True, record_qpos=True)
        return rec, env.movable_positions(rec["qpos"])

    rec, obj = run(params)
    return tasks, rec, obj
