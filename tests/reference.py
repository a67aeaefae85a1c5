"""Plain NumPy references the tests compare the JAX code against (written from the paper's equations)."""

import numpy as np


def dtw_reference(a: np.ndarray, b: np.ndarray) -> float:
    """Eq. 8 by the textbook O(MT) table, float64."""
    m, t = len(a), len(b)
    d = np.full((m + 1, t + 1), np.inf)
    d[0, 0] = 0.0
    for i in range(m):
        for j in range(t):
            cost = np.linalg.norm(np.asarray(a[i], np.float64) - np.asarray(b[j], np.float64))
            d[i + 1, j + 1] = cost + min(d[i, j + 1], d[i + 1, j], d[i, j])
    return float(d[m, t])
