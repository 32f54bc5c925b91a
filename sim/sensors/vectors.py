"""Batched small linear algebra without BLAS.

``vectors @ matrix.T`` on an (N, 3) batch goes through BLAS, whose threads spin on such thin
products and cost several times the arithmetic (measured: 300k x 3 by 3 x 3, 60-115 ms of CPU
against 20 ms for einsum on this project's 2-core machine). The sensors do this for every
ray of every frame, so they use this instead.
"""

from __future__ import annotations

import numpy as np


def rotate(vectors: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """``vectors @ matrix.T`` for a batch of row vectors (N, k) and a (m, k) matrix."""
    return np.einsum("ij,kj->ik", vectors, matrix)
