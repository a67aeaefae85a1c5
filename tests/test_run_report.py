"""What a run tells its user on the console (t2vla_jax/train.py), checked without MJX."""

import t2vla_jax  # noqa: F401
from t2vla_jax import train
from t2vla_jax.config import load_config


def _entry(epoch, episodes):
    return {"epoch": epoch, "success": episodes.count("1") / len(episodes), "ci95": [0.0, 1.0],
            "episodes": episodes}


def test_identical_episodes_compares_every_episode():
    assert train.episode_outcomes([True, False, False, True]) == "1001"
    assert train.identical_episodes(_entry(0, "1001"), _entry(5, "1001"))
    # the same rate with two episodes swapped is not identical
    assert not train.identical_episodes(_entry(0, "1001"), _entry(5, "0101"))
    assert not train.identical_episodes(_entry(0, "1001"), _entry(5, "1011"))
    # one evaluation only (before = after), or entries that do not record their episodes
    assert not train.identical_episodes(_entry(0, "1001"), _entry(0, "1001"))
    old = {"epoch": 0, "success": 0.5, "ci95": [0.0, 1.0]}
    assert not train.identical_episodes(old, dict(old, epoch=5))


def test_before_after_table_notes_identical_episodes():
    cfg = load_config(None, [])
    same = train._before_after(cfg, [_entry(0, "1001"), _entry(3, "1001")], float("nan"))
    assert "identical episode by episode (4 greedy episodes" in same
    moved = train._before_after(cfg, [_entry(0, "1001"), _entry(3, "0101")], float("nan"))
    assert "identical" not in moved and "| after | 3 | 50.0% |" in moved
