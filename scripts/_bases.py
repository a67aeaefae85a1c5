"""What the diagnosis scripts share: a shipped base loaded as (meta, policy, env, params, stats), and the
tasks whose first plan step is pick_place."""


def load_base(path: str, decode: str | None = None):
    """A policy folder (calibrate or the sft stage) with the env it was evaluated in; ``decode`` overrides
    a discrete base's greedy decoding rule."""
    import jax

    from envs.env import make_suite, observation_spec
    from t2vla_jax import checkpoint
    from t2vla_jax.actions import ActionStats
    from t2vla_jax.config import PolicyConfig
    from t2vla_jax.policies import make_policy

    meta = checkpoint.load_policy_meta(path)
    if decode is not None and meta["policy"]["kind"] == "discrete":
        meta = dict(meta, policy=dict(meta["policy"], decode=decode))
    policy = make_policy(PolicyConfig(**meta["policy"]))
    wrist = meta.get("wrist_camera", False)
    env, _ = make_suite(meta["suite"], image_size=meta["image_size"], tasks=meta["tasks"], wrist_camera=wrist)
    spec = observation_spec(meta["image_size"], wrist)
    params = checkpoint.load_policy(path, policy.init(jax.random.PRNGKey(0), spec))
    return meta, policy, env, params, ActionStats.from_json(meta["action_stats"])


def pick_place_tasks(env) -> list[int]:
    """Indices of the tasks whose first plan step is pick_place."""
    from envs.tasks import SKILLS

    skill = env._task_arrays["plan_skill"]
    return [t for t in range(env.n_tasks) if int(skill[t, 0]) == SKILLS.index("pick_place")]
