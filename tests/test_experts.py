import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from t2vla_jax.experts import ExpertPool, elect_local_experts, pool_statistics


def test_local_expert_is_most_confident_valid_rollout_of_each_task():
    task = jnp.array([0, 0, 1, 1, 1, 0, 3])
    conf = jnp.array([-1.0, -0.5, -2.0, -0.1, -0.3, 5.0, -1.0])
    valid = jnp.array([True, True, True, True, True, False, True])  # the 5.0 rollout is invalid
    idx, present = elect_local_experts(task, conf, valid, 4)
    assert list(np.asarray(present)) == [True, True, False, True]
    assert list(np.asarray(idx)[[0, 1, 3]]) == [1, 3, 6]
    # Ties: lowest index; NaN confidence is never elected.
    idx, present = elect_local_experts(jnp.array([0, 0, 0]), jnp.array([jnp.nan, 1.0, 1.0]), jnp.ones(3, bool), 1)
    assert int(idx[0]) == 1 and bool(present[0])


@st.composite
def batches(draw):
    n_tasks = draw(st.integers(1, 4))
    n = draw(st.integers(1, 12))
    task = draw(st.lists(st.integers(0, n_tasks - 1), min_size=n, max_size=n))
    conf = draw(st.lists(st.floats(-50, 0, width=32), min_size=n, max_size=n))
    valid = draw(st.lists(st.booleans(), min_size=n, max_size=n))
    return n_tasks, np.array(task), np.array(conf, np.float32), np.array(valid)


@given(batches())
def test_election_matches_python_loop(batch):
    n_tasks, task, conf, valid = batch
    idx, present = jax.jit(elect_local_experts, static_argnums=3)(task, conf, valid, n_tasks)
    for lt in range(n_tasks):
        members = [i for i in range(len(task)) if task[i] == lt and valid[i]]
        assert bool(present[lt]) == bool(members)
        if members:
            assert conf[int(idx[lt])] == max(conf[i] for i in members)
            assert task[int(idx[lt])] == lt and valid[int(idx[lt])]


def _insert(pool, present, conf, epoch, length=3):
    n = pool.conf.shape[0]
    acts = jnp.broadcast_to(jnp.asarray(conf, jnp.float32)[:, None, None], (n,) + pool.actions.shape[2:])
    return pool.insert(jnp.asarray(present), acts, jnp.full((n,), length), jnp.asarray(conf, jnp.float32), epoch)


def test_pool_keeps_top_k_per_task_in_isolation():
    pool = ExpertPool.empty(n_tasks=2, K=3, T_max=4, A=2)
    stream_0 = [-5.0, -1.0, -3.0, -0.5, -4.0, -2.0]
    for epoch, c in enumerate(stream_0):
        # Task 1 elects nothing in these epochs: it must stay empty.
        pool = _insert(pool, [True, False], [c, 100.0], epoch)
    assert not bool(pool.valid[1].any()) and int(pool.stats()["count"][1]) == 0
    np.testing.assert_allclose(pool.conf[0], [-0.5, -1.0, -2.0])  # the top-3, best first
    np.testing.assert_array_equal(pool.epoch_added[0], [3, 1, 5])
    # Each entry's actions travelled with its confidence.
    np.testing.assert_allclose(pool.actions[0, :, 0, 0], pool.conf[0])
    assert int(pool.valid[0].sum()) == 3  # capacity respected
    pool = _insert(pool, [False, True], [0.0, -7.0], 6)
    np.testing.assert_allclose(pool.conf[0], [-0.5, -1.0, -2.0])  # task 0 untouched
    assert float(pool.conf[1, 0]) == -7.0 and int(pool.valid[1].sum()) == 1


@given(st.lists(st.floats(-100, 0, width=32), min_size=1, max_size=15), st.integers(1, 6))
def test_pool_equals_sorted_top_k_of_all_inserted(stream, k):
    pool = ExpertPool.empty(1, k, 2, 1)
    insert = jax.jit(lambda p, c, e: _insert(p, [True], [c], e))
    for e, c in enumerate(stream):
        pool = insert(pool, c, e)
    want = sorted(np.float32(stream), reverse=True)[:k]
    got = np.asarray(pool.conf[0])[np.asarray(pool.valid[0])]
    np.testing.assert_array_equal(got, want)


def test_non_finite_expert_never_enters():
    pool = _insert(ExpertPool.empty(1, 2, 2, 1), [True], [np.nan], 0)
    assert not bool(pool.valid.any())


def test_pool_statistics_empty_and_single():
    conf = jnp.array([[-1.0, -3.0, -jnp.inf], [-jnp.inf] * 3, [-2.0, -jnp.inf, -jnp.inf]])
    valid = jnp.array([[True, True, False], [False] * 3, [True, False, False]])
    st_ = jax.jit(pool_statistics)(conf, valid)
    np.testing.assert_allclose(st_["c_max"], [-1.0, 0.0, -2.0])
    np.testing.assert_allclose(st_["c_min"], [-3.0, 0.0, -2.0])
    np.testing.assert_allclose(st_["mean"], [-2.0, 0.0, -2.0])
    np.testing.assert_allclose(st_["std"], [1.0, 0.0, 0.0])
    for v in st_.values():
        assert np.isfinite(np.asarray(v)).all()


def test_pool_is_a_pytree_that_jits_and_vmaps():
    pool = ExpertPool.empty(3, 2, 4, 2)
    leaves = jax.tree_util.tree_leaves(pool)
    assert len(leaves) == 5
    # vmap insert over independent pools (e.g. several seeds).
    pools = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), pool)
    acts = jnp.ones((2, 3, 4, 2))
    out = jax.jit(jax.vmap(lambda p, c: p.insert(jnp.ones(3, bool), acts[0], jnp.full(3, 4), c, 0)))(
        pools, jnp.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]))
    np.testing.assert_allclose(out.conf[:, :, 0], [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])
    idx, present = jax.vmap(elect_local_experts, in_axes=(0, 0, 0, None))(
        jnp.array([[0, 1], [1, 1]]), jnp.array([[1.0, 2.0], [3.0, 4.0]]), jnp.ones((2, 2), bool), 2)
    np.testing.assert_array_equal(present, [[True, True], [False, True]])
    np.testing.assert_array_equal(idx[1, 1], 1)
    with pytest.raises(ValueError, match="positive"):
        ExpertPool.empty(0, 5, 10, 7)
