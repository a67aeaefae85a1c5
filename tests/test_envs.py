"""MJX suites. Compiling an MJX step takes ~10-40 s on this CPU, so one goal-suite env and its jitted
functions are shared by the module, and every suite's expert check is a single vmapped rollout."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import tokenizer
from envs.env import ManipulationEnv, make_suite
from envs.expert import rollout_expert
from envs.predicates import pred_at, pred_in, pred_lifted, pred_on, pred_opened, pred_pressed
from envs.tasks import SUITES, load_suite

IMG = 16


@pytest.fixture(scope="module")
def goal():
    env, tasks = make_suite("goal", image_size=IMG)
    reset = jax.jit(jax.vmap(env.reset_to))
    step = jax.jit(jax.vmap(env.step))
    return env, tasks, reset, step


def test_every_suite_has_ten_tasks_and_tokenizes():
    names = set()
    for s in SUITES:
        suite = load_suite(s)
        assert len(suite.tasks) == 10, s
        for t in suite.tasks:
            ids = tokenizer.encode(t.instruction)
            assert ids.dtype == np.int32 and ids.shape == (tokenizer.MAX_TOKENS,)
            assert tokenizer.decode(ids) == t.instruction
            assert tokenizer.UNK not in ids
            names.add((s, t.name))
    assert len(names) == 40


def test_vocabulary_is_a_fixed_file_that_covers_every_shipped_suite():
    vocab = tokenizer.vocabulary()
    assert vocab[:2] == ("<pad>", "<unk>") and len(set(vocab)) == len(vocab)
    shipped = {w for s in SUITES for t in load_suite(s).tasks for w in tokenizer.words(t.instruction)}
    missing = sorted(shipped - set(vocab))
    assert not missing, (f"append {missing} at the end of {tokenizer.VOCABULARY_FILE} (never reorder it: the "
                         "shipped bases' instruction embeddings are indexed by its lines)")
    assert len(vocab) <= 64, "the policies' embedding tables hold 64 ids; more would not load the shipped bases"
    assert tokenizer.unknown_words("push the zebra") == ["zebra"]
    assert list(tokenizer.encode("push the zebra")[:4]) == [vocab.index("push"), vocab.index("the"), tokenizer.UNK, 0]


def test_a_suite_file_kept_elsewhere_loads_by_its_path(tmp_path):
    from t2vla_jax.config import ConfigError, load_config

    path = tmp_path / "my_suite.yaml"
    path.write_text("suite: mine\nscene_from: goal\ntasks:\n"
                    "  - {name: zebra_button, instruction: press the zebra button, success: [[pressed, button]],\n"
                    "     plan: [[press, button]]}\n")
    suite = load_suite(str(path))
    assert suite.task_names == ("zebra_button",) and "button" in [o.name for o in suite.objects]
    assert load_config(None, [f"env.suite={path}", "env.tasks=[zebra_button]"]).env.suite == str(path)
    with pytest.warns(UserWarning, match=r"instruction words \['zebra'\] are not in the tokenizer's vocabulary"):
        env = ManipulationEnv(str(path))
    assert env.n_tasks == 1
    with pytest.raises(ConfigError, match=r"env.suite: suite file '.*nowhere.yaml' does not exist"):
        load_config(None, [f"env.suite={tmp_path / 'nowhere.yaml'}"])
    bad = tmp_path / "bad.yaml"
    bad.write_text("scene_from: goal\ntasks:\n  - {name: x, instruction: press the button, plan: [[press, button]]}\n")
    with pytest.raises(ConfigError, match=r"env.suite: .*bad.yaml task 0 \(x\): missing field 'success'"):
        load_config(None, [f"env.suite={bad}"])


def test_bad_names_raise_clear_errors():
    with pytest.raises(ValueError, match=r"unknown suite 'libero'; valid suites are \['spatial', 'object', 'goal', 'long'\]"):
        make_suite("libero")
    with pytest.raises(ValueError, match=r"unknown task\(s\) \['fly'\] in suite 'goal'; valid tasks are \['red_cube_on_plate'"):
        make_suite("goal", tasks=["fly"])
    with pytest.raises(ValueError, match="image_size must be an int"):
        make_suite("goal", image_size=3)


def test_physics_levers_reach_the_model_and_bad_ones_name_the_option():
    # the shipped scene is the defaults; an override changes the compiled model (benchmarks/scene_levers.py)
    from envs import scene

    objects = list(load_suite("goal").objects)
    default = scene.scene_xml(objects)
    assert default == scene.scene_xml(objects, {}) == scene.scene_xml(objects, dict(scene.PHYSICS_DEFAULTS))
    import mujoco

    m = mujoco.MjModel.from_xml_string(scene.scene_xml(objects, {"iterations": 2, "substeps": 4}))
    assert (m.opt.iterations, m.opt.ls_iterations) == (2, 8) and m.opt.timestep == pytest.approx(0.0125)
    m0 = mujoco.MjModel.from_xml_string(default)
    assert (m0.opt.iterations, m0.opt.timestep) == (4, 0.01)  # timestep * substeps = the 50 ms control step
    with pytest.raises(ValueError, match=r"unknown physics option 'solver'; valid options are \['iterations'"):
        scene.physics_options({"solver": 1})
    with pytest.raises(ValueError, match="'substeps' must be a positive int, got 0"):
        make_suite("goal", physics={"substeps": 0})


def test_reset_step_shapes_dtypes_and_jit_vmap(goal):
    env, tasks, reset, step = goal
    n = 4
    s = reset(jax.random.split(jax.random.PRNGKey(0), n), jnp.arange(n), jnp.arange(n))
    assert s.obs["image"].shape == (n, IMG, IMG, 3) and s.obs["image"].dtype == jnp.uint8
    assert s.obs["proprio"].shape == (n, 6) and s.obs["proprio"].dtype == jnp.float32
    assert s.obs["instruction"].shape == (n, tokenizer.MAX_TOKENS) and s.obs["instruction"].dtype == jnp.int32
    assert env.observation_size["image"] == (IMG, IMG, 3) and env.action_size == 7
    s2 = step(s, jnp.zeros((n, 7)))
    same = jax.tree_util.tree_map(lambda a, b: a.shape == b.shape and a.dtype == b.dtype, s.obs, s2.obs)
    assert all(jax.tree_util.tree_leaves(same)), same  # every observation field keeps its shape and dtype
    assert s2.info["step"].tolist() == [1] * n
    assert not bool(s2.done.any())
    assert not bool(s2.metrics["success"].any())  # nothing is solved at the start
    # The image shows the scene: many distinct colours.
    img = np.asarray(s.obs["image"][0]).reshape(-1, 3)
    assert len(np.unique(img, axis=0)) > 8
    # The optional wrist camera looks down at the table from the gripper, at any resolution.
    data0 = jax.tree_util.tree_map(lambda x: x[0], s.pipeline_state)
    wrist = jax.jit(lambda d: env.render(d, size=12, wrist=True))(data0)
    assert wrist.shape == (12, 12, 3) and wrist.dtype == jnp.uint8
    # ... and sees the table, the objects and the fingers, not the inside of the hand it sits in
    colours, counts = np.unique(np.asarray(wrist).reshape(-1, 3), axis=0, return_counts=True)
    assert len(colours) > 4 and counts.max() < 0.9 * counts.sum()
    assert not np.array_equal(np.asarray(wrist), np.asarray(jax.jit(lambda d: env.render(d, size=12))(data0)))


def test_video_renderer_is_compiled_once_per_env_and_size(goal):
    """Every video of a run reuses one jitted renderer: a second call of the same shapes does not compile."""
    from envs.render import qpos_renderer, render_qpos

    env = goal[0]
    assert qpos_renderer(env, 8) is qpos_renderer(env, 8) and qpos_renderer(env, 8) is not qpos_renderer(env, 12)
    q = np.broadcast_to(np.asarray(env.sys.qpos0, np.float32), (2, 1, env.sys.nq))
    first = render_qpos(env, q, 8)
    assert first.shape == (2, 1, 8, 8, 3) and first.dtype == np.uint8
    size_before = qpos_renderer(env, 8)._cache_size()
    np.testing.assert_array_equal(render_qpos(env, q, 8), first)
    assert qpos_renderer(env, 8)._cache_size() == size_before == 1


def test_out_of_bounds_actions_are_clipped(goal):
    env, tasks, reset, step = goal
    # batch 4 everywhere in this module: every other batch size would compile reset and step again
    s = reset(jax.random.split(jax.random.PRNGKey(1), 4), jnp.zeros(4, jnp.int32), jnp.full(4, -1))
    big = step(s, jnp.array([[9.0, -9.0, 9.0, 5.0, 5.0, 9.0, 9.0]] * 4))
    unit = step(s, jnp.array([[1.0, -1.0, 1.0, 1.0, 1.0, 1.0, 1.0]] * 4))
    np.testing.assert_array_equal(big.pipeline_state.qpos, unit.pipeline_state.qpos)


def test_eval_initial_states_are_fixed_and_sampled_ones_vary(goal):
    env, tasks, reset, step = goal
    keys = jax.random.split(jax.random.PRNGKey(2), 4)
    a = reset(keys, jnp.zeros(4, jnp.int32), jnp.array([7, 7, -1, -1]))
    b = reset(jax.random.split(jax.random.PRNGKey(3), 4), jnp.zeros(4, jnp.int32), jnp.array([7, 7, -1, -1]))
    q_a, q_b = np.asarray(a.pipeline_state.qpos), np.asarray(b.pipeline_state.qpos)
    np.testing.assert_array_equal(q_a[0], q_b[0])  # init index 7: independent of the key
    np.testing.assert_array_equal(q_a[0], q_a[1])
    assert not np.array_equal(q_a[2], q_b[2])  # sampled: depends on the key
    assert int(a.info["init_index"][0]) == 7 and int(a.info["init_index"][2]) == -1


def test_selection_states_are_fixed_and_disjoint_from_the_evaluation_states(goal):
    """The selection set (envs.tasks.STATE_SET_OFFSETS) is another fixed stream: reproducible, and none
    of its first states places the objects as any evaluation state does."""
    from envs.tasks import N_EVAL_INITS, state_offset

    env = goal[0]
    pos = jax.jit(jax.vmap(lambda i: env.sample_init(env.eval_init_rng(jnp.int32(0), i), jnp.int32(0))[0]))
    ev = np.asarray(pos(jnp.arange(N_EVAL_INITS)))
    sel = np.asarray(pos(jnp.arange(N_EVAL_INITS) + state_offset("selection")))
    np.testing.assert_array_equal(sel, np.asarray(pos(jnp.arange(N_EVAL_INITS) + state_offset("selection"))))
    gaps = np.abs(ev[:, None] - sel[None]).reshape(N_EVAL_INITS, N_EVAL_INITS, -1).max(-1)
    assert gaps.min() > 1e-4
    assert state_offset("evaluation") == 0
    with pytest.raises(ValueError, match="evaluation"):
        state_offset("test")


def test_predicates_on_hand_set_states():
    half_cube = jnp.array([0.02, 0.02, 0.02])
    half_plate = jnp.array([0.06, 0.06, 0.005])
    plate = jnp.array([0.0, 0.1, 0.005])
    assert pred_on(jnp.array([0.01, 0.11, 0.031]), plate, 0.0, half_cube, half_plate)
    assert not pred_on(jnp.array([0.01, 0.11, 0.08]), plate, 0.0, half_cube, half_plate)  # held above
    assert not pred_on(jnp.array([0.10, 0.11, 0.031]), plate, 0.0, half_cube, half_plate)  # beside
    # A plate turned by 45 degrees: a corner point beyond the axis-aligned edge is still over it.
    assert pred_on(jnp.array([0.07, 0.1, 0.031]), plate, jnp.pi / 4, half_cube, half_plate)
    basket, inner = jnp.array([0.2, 0.1, 0.0]), jnp.array([0.055, 0.055, 0.03])
    assert pred_in(jnp.array([0.21, 0.09, 0.02]), basket, 0.0, inner, 0.0)
    assert not pred_in(jnp.array([0.21, 0.09, 0.09]), basket, 0.0, inner, 0.0)  # above the rim
    assert not pred_in(jnp.array([0.30, 0.09, 0.02]), basket, 0.0, inner, 0.0)
    assert pred_lifted(jnp.array([0.0, 0.0, 0.1]), half_cube, 0.05)
    assert not pred_lifted(jnp.array([0.0, 0.0, 0.02]), half_cube, 0.05)
    assert pred_opened(jnp.float32(0.07), 0.05) and not pred_opened(jnp.float32(0.01), 0.05)
    assert pred_pressed(jnp.float32(-0.012)) and not pred_pressed(jnp.float32(-0.002))
    region = jnp.array([-0.3, -0.12, -0.06, 0.09])
    assert pred_at(jnp.array([-0.2, 0.0, 0.02]), half_cube, region)
    assert not pred_at(jnp.array([0.0, 0.0, 0.02]), half_cube, region)


def test_success_of_a_real_state_set_by_hand(goal):
    env, tasks, reset, step = goal
    s = reset(jax.random.split(jax.random.PRNGKey(4), 4), jnp.zeros(4, jnp.int32), jnp.zeros(4, jnp.int32))
    data = jax.tree_util.tree_map(lambda x: x[0], s.pipeline_state)
    plate = env.entity_names.index("plate")
    pos, *_ = env.entity_state(data)
    # Put the red cube's free joint on top of the plate: task 0 (red cube on plate) becomes true.
    qadr = env.movable_qpos_addresses[[o.name for o in env.suite.movables].index("red_cube")]
    qpos = data.qpos.at[qadr:qadr + 3].set(pos[plate] + jnp.array([0.0, 0.0, 0.005 + 0.02 + 0.001]))
    from mujoco import mjx
    moved = mjx.kinematics(env.sys, data.replace(qpos=qpos))
    assert bool(env.success(moved, 0)) and not bool(env.success(data, 0))
    assert not bool(env.success(moved, 1))  # another task's predicate stays false
    # the public accessors read the same state: the cube's position where it was put, one row per task
    cube = [o.name for o in env.suite.movables].index("red_cube")
    np.testing.assert_allclose(np.asarray(env.movable_positions(qpos)[cube]), np.asarray(qpos[qadr:qadr + 3]))
    assert env.movable_positions(jnp.stack([qpos, qpos])).shape == (2, len(env.suite.movables), 3)
    assert env.instructions.shape[0] == env.n_tasks == env.task_arrays["horizon"].shape[0]


@pytest.fixture(scope="module")
def goal_expert_rollouts():
    """64 expert episodes of the goal suite in one vmapped MJX rollout (also the deadlock check): 48 distinct
    (task, initial state) pairs, then the first 16 pairs again, 8 with their keys and 8 with new ones."""
    env, tasks = make_suite("goal", camera_enabled=False)
    distinct = jnp.arange(48)
    lanes = jnp.concatenate([distinct, distinct[:16]])
    task_id, init = lanes % env.n_tasks, lanes // env.n_tasks
    first = jax.random.split(jax.random.PRNGKey(0), 48)
    keys = jnp.concatenate([first, first[:8], jax.random.split(jax.random.PRNGKey(9), 8)])
    f = jax.jit(jax.vmap(lambda k, t, i: rollout_expert(env, k, t, i, int(tasks.horizon.max()))))
    _, traj = f(keys, task_id, init)
    return env, task_id, jax.device_get(traj)


def test_goal_expert_succeeds_at_batch_64(goal_expert_rollouts):
    env, task_id, traj = goal_expert_rollouts
    ever = traj["success"].any(axis=1)
    for t in range(env.n_tasks):
        rate = ever[np.asarray(task_id) == t].mean()
        assert rate >= 0.8, f"{env.suite.tasks[t].name}: expert success {rate:.2f}"
    assert ever.mean() >= 0.95
    # Demonstrations end with the robot stopped: the last 10 steps move the gripper by < 1 mm each.
    ee = traj["proprio"][:, -11:, :3]
    assert np.abs(np.diff(ee, axis=1)).max() < 1e-3


def test_same_key_same_episode(goal_expert_rollouts):
    """The same task, initial state and key give the same episode in another lane of the batch; other keys
    give other paces and paths. (The same seed across calls: the demos' reproducibility test.)"""
    _, _, traj = goal_expert_rollouts
    np.testing.assert_array_equal(traj["qpos"][48:56], traj["qpos"][:8])
    other, first = traj["action"][56:], traj["action"][8:16]
    assert all(not np.allclose(a, b) for a, b in zip(other, first))


# The long suite (the hardest plans) on CPU; spatial and object are covered by the 50-init expert table
# measured on the GPU (docs/ENVS.md), which keeps this suite's CPU time in budget.
@pytest.mark.parametrize("suite", ["long"])
def test_expert_succeeds_on_every_task_sample(suite):
    env, tasks = make_suite(suite, camera_enabled=False)
    n = 2 * env.n_tasks
    task_id = jnp.arange(n) % env.n_tasks
    init = jnp.arange(n) // env.n_tasks
    f = jax.jit(jax.vmap(lambda k, t, i: rollout_expert(env, k, t, i, int(tasks.horizon.max()))))
    _, traj = f(jax.random.split(jax.random.PRNGKey(0), n), task_id, init)
    ever = np.asarray(traj["success"]).any(axis=1)
    failed = [env.suite.tasks[int(t)].name for t, ok in zip(task_id, ever) if not ok]
    assert len(failed) <= 1, f"expert failed on {failed}"


def test_works_with_brax_training_wrappers():
    from brax.envs.wrappers.training import wrap

    # without the camera: the wrappers see the same interface, and it compiles in a fraction of the time
    env, _ = make_suite("goal", camera_enabled=False)
    wrapped = wrap(env, episode_length=3, action_repeat=1)  # Vmap + Episode + AutoReset
    s = jax.jit(wrapped.reset)(jax.random.split(jax.random.PRNGKey(0), 2))
    step = jax.jit(wrapped.step)
    for _ in range(3):
        s = step(s, jnp.zeros((2, 7)))
    assert s.obs["proprio"].shape == (2, 6) and "image" not in s.obs
    assert s.done.tolist() == [1.0, 1.0]  # the episode wrapper's horizon
    assert "success" in s.metrics
