"""The notebooks in notebooks/, executed top to bottom on small shapes, and the check that they are
committed without outputs.

Each notebook runs in its own python3 kernel (nbclient) from the repository root, with a cell inserted
after its ``parameters`` cell that sets the sizes below (papermill's convention): the notebook's own
defaults are laptop sizes, these are the smallest that still exercise every cell. A failing cell fails
the test with the cell's traceback; the executed copy is left in the test's temporary folder.
"""

import json
import os

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
NB_DIR = os.path.join(ROOT, "notebooks")
NOTEBOOKS = sorted(f for f in os.listdir(NB_DIR) if f.endswith(".ipynb"))
CELL_TIMEOUT_S = 900  # a cell that compiles MJX functions takes a minute or two on a 2-core CPU

# The sizes injected into each notebook ({name: value}); OUT_DIR / RUN_ROOT are set to the test's tmp_path.
SMALL = {
    "01_quickstart.ipynb": {"TASKS": ["next_to_green_box"], "N_INITS": 2, "VIDEO_SIZE": 48, "FRAME_STRIDE": 8},
    "02_reward_step_by_step.ipynb": {"TASKS": ["next_to_green_box", "on_green_box"], "GROUPS": 2, "GROUP_SIZE": 2,
                                     "MAX_STEPS": 64, "POOL_BATCHES": 1},
    # one arm: the notebook loops over ARMS, so one runs every line (the oracle's reward has its own tests)
    "03_test_time_rl.ipynb": {"TASKS": ["next_to_green_box"], "EPOCHS": 1, "GROUPS": 2, "GROUP_SIZE": 2,
                              "MINIBATCHES": 1, "EVAL_INITS": 1, "EVAL_EVERY": 1, "MAX_STEPS": 48, "VIDEOS": 0,
                              "ARMS": {"t2vla": "reward.mode=t2vla"}},
    "04_bring_your_own.ipynb": {"OTHER_TASKS": [], "WIDTH": 16, "DEMOS_PER_TASK": 1, "SFT_STEPS": 4,
                                "SFT_BATCH": 8, "EPOCHS": 1, "GROUPS": 1, "GROUP_SIZE": 2},
}
OUTPUT_DIRS = {"01_quickstart.ipynb": "OUT_DIR", "03_test_time_rl.ipynb": "RUN_ROOT"}


def _load(name):
    with open(os.path.join(NB_DIR, name)) as f:
        return json.load(f)


def _tags(cell):
    return cell.get("metadata", {}).get("tags", [])


def test_every_notebook_has_small_sizes():
    assert set(SMALL) == set(NOTEBOOKS), "give every notebook in notebooks/ its small sizes in SMALL"


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_notebook_is_committed_without_outputs(name):
    """Outputs of a CPU run go stale with every library change; the tests execute the notebooks instead."""
    nb = _load(name)
    for i, cell in enumerate(nb["cells"]):
        if cell["cell_type"] == "code":
            assert cell.get("outputs") == [], f"{name}: cell {i} has outputs (clear them before committing)"
            assert cell.get("execution_count") is None, f"{name}: cell {i} has an execution count"
    code = [c for c in nb["cells"] if c["cell_type"] == "code"]
    assert "google.colab" in "".join(code[0]["source"]), f"{name}: the first code cell installs the package on Colab"
    assert sum("parameters" in _tags(c) for c in code) == 1, f"{name}: needs exactly one cell tagged 'parameters'"


# The two notebooks that train run from tests/test_notebooks_training.py, so that the two test workers
# (``--dist loadfile``) share the notebooks.
TRAINING = ("03_test_time_rl.ipynb", "04_bring_your_own.ipynb")


@pytest.mark.timeout(1800)
@pytest.mark.parametrize("name", [n for n in NOTEBOOKS if n not in TRAINING])
def test_notebook_runs(name, tmp_path):
    run_notebook(name, tmp_path)


def run_notebook(name, tmp_path):
    import nbformat
    from nbclient import NotebookClient

    nb = nbformat.read(os.path.join(NB_DIR, name), as_version=4)
    sizes = dict(SMALL[name])
    if name in OUTPUT_DIRS:
        sizes[OUTPUT_DIRS[name]] = str(tmp_path / "out")
    at = next(i for i, c in enumerate(nb.cells) if "parameters" in _tags(c))
    for key in sizes:
        assert f"{key} =" in nb.cells[at].source, f"{name}: the parameters cell sets no {key}"
    cell = nbformat.v4.new_code_cell("# injected by tests/test_notebooks.py\n" +
                                     "\n".join(f"{k} = {v!r}" for k, v in sizes.items()))
    cell.metadata["tags"] = ["injected-parameters"]
    nb.cells.insert(at + 1, cell)
    client = NotebookClient(nb, timeout=CELL_TIMEOUT_S, kernel_name="python3",
                            resources={"metadata": {"path": ROOT}})
    try:
        client.execute()
    finally:
        nbformat.write(nb, str(tmp_path / name))
