"""Matrix products whose every row (or column) is computed on its own, so that a plan's scores never depend on the
other plans of the batch.

BLAS computes ``a @ b`` in tiles: the rounding of one output column depends on where it falls in a tile, so the
same plan scored with other plans differs in the last bits (about 1e-14). These products run one small product
per plan instead (numpy's stacked ``matmul``), as fast for the scorer's sizes and the same for any batch, which is
what lets a plan be scored in any batch, in any process (``rtw_drive.distributed``), with the same result.
"""

from __future__ import annotations

import numpy as np


def rows_matmul(y: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``y @ b`` for (..., K) rows and a (K, P) matrix, each row's product on its own: (..., P)."""
    return np.matmul(y[..., None, :], b)[..., 0, :]


def cols_matmul(a: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``a @ x`` for an (M, K) matrix and (K, N) columns, each column's product on its own: (M, N)."""
    return np.matmul(a, np.ascontiguousarray(x.T)[..., None])[..., 0].T
