"""Sparse symmetric solves for Newton steps: CHOLMOD when available, SuperLU otherwise.

CHOLMOD (shipped inside the ``cvxopt`` wheel) factorises our stiffness
matrices about 5-7x faster than SuperLU on these 2-core machines.  It needs a
positive definite matrix and raises ArithmeticError otherwise; the caller
(``newton.py``) then falls back to the projected (PSD) Hessian or SuperLU.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

try:  # optional fast path
    import cvxopt
    import cvxopt.cholmod as _cholmod

    _cholmod.options["supernodal"] = 2
    HAVE_CHOLMOD = True
except ImportError:  # pragma: no cover - depends on the environment
    HAVE_CHOLMOD = False


class NotPositiveDefinite(ArithmeticError):
    """Raised by ``solve_spd`` when the matrix is not positive definite."""


def solve_spd(a, b):
    """x with A x = b for a symmetric positive definite sparse A (n, n), b (n,) or (n, k).

    Raises NotPositiveDefinite when CHOLMOD finds a non-positive pivot.
    Without cvxopt, uses SuperLU (which does not test definiteness).
    """
    b = np.asarray(b, dtype=float)
    if not HAVE_CHOLMOD:
        return spla.splu(sp.csc_matrix(a)).solve(b)
    low = sp.tril(sp.csc_matrix(a), format="coo")
    m = cvxopt.spmatrix(cvxopt.matrix(low.data.astype(float)), cvxopt.matrix(low.row.astype(int)),
                        cvxopt.matrix(low.col.astype(int)), size=a.shape)
    rhs = cvxopt.matrix(b.reshape(b.shape[0], -1).copy())
    try:
        _cholmod.linsolve(m, rhs)
    except ArithmeticError as exc:
        raise NotPositiveDefinite(str(exc)) from exc
    return np.array(rhs).reshape(b.shape)


def solve_symmetric(a, b):
    """x with A x = b for a symmetric (possibly indefinite) sparse A, by SuperLU."""
    return spla.splu(sp.csc_matrix(a)).solve(np.asarray(b, dtype=float))
