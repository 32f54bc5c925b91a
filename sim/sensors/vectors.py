"""Batched small linear algebra: rotate a batch of row vectors.

``vectors @ matrix.T`` on an (N, 3) batch is a thin matrix product. Single-threaded BLAS does
it several times faster than ``einsum`` (measured on this project's 2-core machine: 43k x 3 by
3 x 3 in 0.3 ms against 1.5 ms; 43k x 3 by 3 x 10 in 0.8 ms against 4.5 ms), but BLAS's own
threads spin on such products and cost several times the arithmetic (300k x 3 by 3 x 3: 12 ms
of CPU against 2.4 ms single-threaded). The sensor worker processes, where every ray of every
frame is rotated, therefore run BLAS single-threaded (``sim.sensors.frames``).
"""

from __future__ import annotations

import numpy as np


def rotate(vectors: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """``vectors @ matrix.T`` for a batch of row vectors (N, k) and a (m, k) matrix."""
    return np.matmul(vectors, np.asarray(matrix).T)
