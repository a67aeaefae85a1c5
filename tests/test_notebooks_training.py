"""The notebooks that train (test-time RL, bring your own policy and task), executed as in
tests/test_notebooks.py; apart from it so that the other test worker takes them."""

import pytest

from test_notebooks import NOTEBOOKS, TRAINING, run_notebook


def test_the_training_notebooks_exist():
    assert set(TRAINING) <= set(NOTEBOOKS)


@pytest.mark.timeout(1800)
@pytest.mark.parametrize("name", TRAINING)
def test_training_notebook_runs(name, tmp_path):
    run_notebook(name, tmp_path)
