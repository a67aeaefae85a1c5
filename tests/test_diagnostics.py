"""The diagnosis scripts' own logic: the failure-mode classifier and the expert's blurred view (no MJX)."""

import jax.numpy as jnp
import numpy as np
import pytest

from experiments import expert_tolerance as tol
from experiments import failure_modes as fm


def _episode(target_path, other_path=None, ee_path=None, success=False, t=10):
    """(success, ee, obj) of a t-step episode with two movable objects; paths are (t, 3) arrays."""
    still = np.tile([[0.3, 0.3, 0.02]], (t, 1))
    obj = np.stack([target_path, still if other_path is None else other_path], axis=1)
    ee = np.tile([[0.0, 0.0, 0.2]], (t, 1)) if ee_path is None else ee_path
    s = np.zeros(t, bool)
    s[-1] = success
    return s, ee, obj


def _line(a, b, t=10):
    return np.linspace(a, b, t)


@pytest.mark.parametrize("case,outcome", [
    ("success", "success"),
    ("lifted", "lifted"),
    ("wrong", "wrong object"),
    ("reached", "reached"),
    ("missed", "not reached"),
])
def test_failure_outcomes(case, outcome):
    cube = np.tile([[0.0, 0.0, 0.02]], (10, 1))
    down_on_cube = _line([0.0, 0.0, 0.2], [0.005, 0.0, 0.05])
    down_beside = _line([0.03, 0.0, 0.2], [0.03, 0.0, 0.05])
    raised = _line([0.0, 0.0, 0.02], [0.0, 0.0, 0.08])
    other_raised = _line([0.3, 0.3, 0.02], [0.3, 0.3, 0.08])
    episode = {
        "success": _episode(raised, ee_path=down_on_cube, success=True),
        "lifted": _episode(raised, ee_path=down_on_cube),
        "wrong": _episode(cube, other_path=other_raised, ee_path=down_beside),
        "reached": _episode(cube, ee_path=down_on_cube),
        "missed": _episode(cube, ee_path=down_beside),
    }[case]
    k, closest = fm.classify(*episode, target=0)
    assert fm.OUTCOMES[k] == outcome
    if case == "missed":  # the closest approach counts only while the gripper is low
        assert closest == pytest.approx(0.03, abs=1e-6)


def test_failure_closest_approach_is_infinite_if_never_low():
    cube = np.tile([[0.0, 0.0, 0.02]], (10, 1))
    k, closest = fm.classify(*_episode(cube), target=0)
    assert fm.OUTCOMES[k] == "not reached" and closest == float("inf")


class _FakeEnv:
    def __init__(self):
        self.calls = []

    def entity_state(self, data):
        return jnp.zeros((3, 3)), jnp.ones(3), jnp.zeros(3), jnp.zeros(3)

    def step(self, state, action):
        self.calls.append("step")
        return self.entity_state(None)[0]  # what success would be judged on


def test_blurred_view_perturbs_only_what_the_expert_reads():
    env = _FakeEnv()
    offset = jnp.asarray([[0.01, -0.02], [0.0, 0.0], [0.03, 0.0]])
    view = tol._BlurredView(env, offset, 0.0)
    pos, yaw, _, _ = view.entity_state(None)
    np.testing.assert_allclose(pos[:, :2], offset)
    np.testing.assert_allclose(pos[:, 2], 0.0)
    np.testing.assert_allclose(yaw, 0.0)  # yaw-blind
    # the env's own methods (its step and success check) see the true state
    np.testing.assert_allclose(view.step(None, None), 0.0)
    assert env.calls == ["step"]


def test_position_probe_r2_finds_a_linear_signal_and_not_noise():
    from experiments import position_probe as probe
    rng = np.random.default_rng(0)
    x = rng.normal(size=(50, 8))
    signal = x[:, :2] @ np.array([[1.0, 0.5], [-0.3, 2.0]])
    assert np.all(probe.ridge_cv_r2(x, signal, alpha=1e-3) > 0.99)
    assert np.all(probe.ridge_cv_r2(x, rng.normal(size=(50, 2))) < 0.2)
