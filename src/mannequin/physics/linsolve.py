"""Sparse symmetric positive definite solves: MKL PARDISO when installed, SuperLU otherwise.

``SpdFactor`` keeps one sparsity pattern (the lower triangle, CSC): the fill-reducing
ordering and symbolic analysis are done once, every ``factorize(values)`` is numeric only
(with PARDISO; SuperLU has no separate symbolic phase), and ``solve`` reuses the factor for
any number of right-hand sides (Newton iterations on one mesh, the Laplacian's per-command
solves).  ``factorize`` raises ``NotPositiveDefinite`` for a matrix that is not positive
definite, with either backend: the shell's Newton solver relies on it to switch to its
projected Hessian.

Backends (``BACKEND``, chosen at import; ``MANNEQUIN_LINSOLVE=superlu`` forces the fallback):

* ``pardiso``: MKL PARDISO (the ``mkl`` wheel, x86_64; Intel Simplified Software License)
  called through ctypes, real SPD Cholesky (mtype 2, METIS ordering): a non-positive pivot
  is PARDISO error -4.  One thread (MKL's sequential layer) unless
  ``MANNEQUIN_PARDISO_THREADS`` says more.
* ``superlu``: SciPy's SuperLU in symmetric mode (minimum degree on A^T + A, diagonal
  pivots), so U = D L^T and the signs of U's diagonal are the inertia.

Why (``python -m bench linsolve``: results/bench/linsolve.csv / .png; 2-core machine shared
with other jobs, load average 2-14; CPU seconds by process_time, the minimum over rounds
that take every backend in turn).  The shell's K_ff (element-projected, free dofs) on the
shoulder skin, standard mesh (n 44978, 2.35 M lower-triangle entries) / coarse (n 11299):

    backend                           analyse+factor  refactor       solve    indefinite
    MKL PARDISO SPD, 1 thread          1.00 / 0.23    0.33 / 0.058   0.026    error -4
    cvxopt CHOLMOD supernodal          1.10 / 0.21    0.49 / 0.068   0.026    raises
    scikit-sparse CHOLMOD supernodal   4.05 / 0.64    3.24 / 0.64    0.045    raises
    cvxopt CHOLMOD simplicial (LDL')   10.6 / 1.22    10.9 / 1.20    0.039    D check
    PARDISO indefinite + inertia       1.23 / 0.27    0.61 / 0.081   0.040    inertia
    pypardiso's API (LU, mtype 11)     3.39 / 1.49    2.24 / 0.48    0.117    cannot tell
    SuperLU symmetric mode             6.01 / 0.72    7.04 / 0.64    0.076    U diagonal
    SuperLU COLAMD (SciPy's default)   31.4 / 2.78    32.4 / 2.45    0.192    cannot tell

(scikit-sparse 0.4.16 on Debian 12's libcholmod3 and reference BLAS; 0.5 needs SuiteSparse 7.)
Every backend's residual is below 2e-14 except SuperLU COLAMD's 1.2e-13.  With 2 MKL
threads (OpenMP layer) the standard refactorisation took 0.38 CPU s / 0.76 s wall against
1 thread's 0.40 / 0.81 s (load average 10-28): no gain on this machine, so one thread
by default.

The Laplacian (standard n 7767 / coarse n 1973, 3 right-hand sides) is factorised once and
solved per command: solves SuperLU symmetric 6.6 / 2.2 ms, PARDISO 7.8 / 3.3 ms (7.3 ms
wall), so ``SpdFactor(..., supernodal=False)``, what ``laplacian.py`` asks for, takes SuperLU
(its factorisation, once: 0.29 / 0.038 s).

CHOLMOD (cvxopt: GPL-3.0+; Debian's libcholmod under scikit-sparse: its Supernodal module
is GPL-2.0+) is not used: the project is Apache-2.0 (LICENSE) and keeps its runtime
dependencies permissive; PARDISO is also the fastest measured.
"""

from __future__ import annotations

import atexit
import ctypes
import os
import threading

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

#: bytes of freed memory the C allocator keeps for reuse (see ``keep_freed_memory``)
KEEP_FREED_BYTES = 256 * 1024 * 1024


def keep_freed_memory(nbytes=KEEP_FREED_BYTES):
    """Let glibc's malloc reuse freed numpy buffers of up to ``nbytes`` instead of unmapping them.

    Every vectorised step here makes temporaries of 0.1-100 MB.  With glibc's
    defaults each one is a fresh mmap (or the heap top is trimmed after it is
    freed), so every temporary pays one page fault per 4 kB on first touch:
    measured 0.4 ms for a (9, 5800) product that computes in 0.01 ms, and the
    same share of the FEM assembly.  Raising the mmap and trim thresholds
    (mallopt M_MMAP_THRESHOLD, M_TRIM_THRESHOLD) keeps the pages mapped.
    Process-wide and idempotent; returns False (and does nothing) without glibc.
    """
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6")
        m_trim_threshold, m_mmap_threshold = -1, -3
        return bool(libc.mallopt(m_trim_threshold, int(nbytes)) and libc.mallopt(m_mmap_threshold, int(nbytes)))
    except (OSError, AttributeError):  # pragma: no cover - not glibc
        return False


keep_freed_memory()  # at import: every process that runs the physics benefits (nodes included)


def dot(a, b):
    """a . b of two arrays of the same shape (flattened), without BLAS.

    OpenBLAS threads its level-1 kernels beyond ~10^4 entries; on a loaded
    2-core machine every such call then waits milliseconds for a thread
    hand-off (measured 5 ms per norm of a 17k-dof residual, and 10-20 ms for
    a 17k x 29 matrix-vector product), and the woken thread keeps spinning
    against the main one.  numpy's einsum loop takes microseconds.
    """
    return float(np.einsum("i,i->", np.ravel(a), np.ravel(b)))


def norm(a):
    """Euclidean norm of an array (flattened), without BLAS (see ``dot``)."""
    return float(np.sqrt(dot(a, a)))


class NotPositiveDefinite(ArithmeticError):
    """Raised by ``SpdFactor.factorize`` / ``solve_spd`` when the matrix is not positive definite."""


def lower_pattern(a):
    """Lower triangle of a square sparse matrix as CSC, sorted indices, explicit zeros kept."""
    low = sp.tril(sp.csc_matrix(a), format="csc")
    low.sort_indices()
    return low


# -- MKL PARDISO through ctypes -----------------------------------------------------------
_PARDISO_SPD = 2  # mtype: real symmetric positive definite
_PARDISO_NOT_POSDEF = -4  # error: zero or negative pivot (mtype 2: not positive definite)
_MKL_THREADING_SEQUENTIAL = 1


def _find_mkl_rt():
    """Path of MKL's single dynamic library: the ``mkl`` wheel's file, else the system's."""
    try:
        from importlib import metadata

        for f in metadata.files("mkl") or ():
            if f.name.startswith("libmkl_rt.so"):
                return str(f.locate())
    except metadata.PackageNotFoundError:
        pass
    import ctypes.util

    return ctypes.util.find_library("mkl_rt")


def _load_pardiso():
    """(pardiso function, threads) or None when MKL is not installed or not wanted."""
    if os.environ.get("MANNEQUIN_LINSOLVE", "").lower() == "superlu":
        return None
    path = _find_mkl_rt()
    if not path:
        return None
    try:
        lib = ctypes.CDLL(path)  # RTLD_LOCAL: MKL's BLAS symbols do not shadow numpy's OpenBLAS
        fn = lib.pardiso
    except (OSError, AttributeError):  # pragma: no cover - broken install
        return None
    threads = max(1, int(os.environ.get("MANNEQUIN_PARDISO_THREADS", "1")))
    if threads == 1:  # before any MKL call: no OpenMP runtime, no spinning worker thread
        lib.MKL_Set_Threading_Layer(ctypes.c_int(_MKL_THREADING_SEQUENTIAL))
    else:
        lib.MKL_Set_Num_Threads(ctypes.c_int(threads))
    i32 = ctypes.POINTER(ctypes.c_int32)
    fn.argtypes = [
        ctypes.POINTER(ctypes.c_int64),
        i32,
        i32,
        i32,
        i32,
        i32,
        ctypes.c_void_p,
        i32,
        i32,
        i32,
        i32,
        i32,
        i32,
        ctypes.c_void_p,
        ctypes.c_void_p,
        i32,
    ]
    fn.restype = None
    return fn, threads


_PARDISO = _load_pardiso()
HAVE_PARDISO = _PARDISO is not None
#: use the fast backend (PARDISO) when it is installed: newton.py keys its cached factors on
#: it, and tests set it False to run the SuperLU fallback.  Read when an ``SpdFactor`` is made.
USE_PARDISO = HAVE_PARDISO
#: the backend a new ``SpdFactor`` uses: "pardiso" or "superlu"
BACKEND = "pardiso" if HAVE_PARDISO else "superlu"


def pardiso_call(pt, mtype, phase, a, ia, ja, perm, iparm, b):
    """One call of MKL's ``pardiso`` (one matrix, message level 0) on the CSR upper triangle
    (a, ia, ja) with handle ``pt`` (64 int64), ``iparm`` (64 int32) and right-hand sides b
    (n, k) Fortran order; returns (x (n, k), PARDISO's error code)."""
    x = np.zeros_like(b)
    err = ctypes.c_int32(0)
    i32 = ctypes.c_int32
    _PARDISO[0](
        pt.ctypes.data_as(ctypes.POINTER(ctypes.c_int64)),
        ctypes.byref(i32(1)),
        ctypes.byref(i32(1)),
        ctypes.byref(i32(mtype)),
        ctypes.byref(i32(phase)),
        ctypes.byref(i32(len(ia) - 1)),
        a.ctypes.data,
        ia.ctypes.data_as(ctypes.POINTER(i32)),
        ja.ctypes.data_as(ctypes.POINTER(i32)),
        perm.ctypes.data_as(ctypes.POINTER(i32)),
        ctypes.byref(i32(b.shape[1])),
        iparm.ctypes.data_as(ctypes.POINTER(i32)),
        ctypes.byref(i32(0)),
        b.ctypes.data,
        x.ctypes.data,
        ctypes.byref(err),
    )
    return x, err.value


class _Pardiso:
    """One PARDISO handle: phase 11 (ordering, symbolic) here, 22 (numeric) per factorize,
    33 (solve).  The lower triangle in CSC is the upper triangle in CSR, which is what
    PARDISO takes for symmetric matrices; indices are zero-based (iparm 35)."""

    def __init__(self, indptr, indices, n):
        self.n = n
        self._ia = np.ascontiguousarray(indptr, dtype=np.int32)
        self._ja = np.ascontiguousarray(indices, dtype=np.int32)
        self._a = np.ones(self._ja.size)
        self._pt = np.zeros(64, dtype=np.int64)  # PARDISO's internal handle
        ip = np.zeros(64, dtype=np.int32)
        ip[0] = 1  # the entries below are set; the others 0
        ip[1] = 2  # METIS nested dissection ordering
        ip[34] = 1  # zero-based indexing
        self._iparm = ip
        self._perm = np.zeros(1, dtype=np.int32)
        self._lock = threading.Lock()  # one handle is not safe for concurrent calls
        self._alive = False
        err = self._call(11, np.zeros((n, 1)))[1]
        if err:
            raise RuntimeError(f"PARDISO analysis failed (error {err})")
        self._alive = True

    def _call(self, phase, b):
        with self._lock:
            return pardiso_call(self._pt, _PARDISO_SPD, phase, self._a, self._ia, self._ja, self._perm, self._iparm, b)

    def factorize(self, data):
        self._a[:] = data
        err = self._call(22, np.zeros((self.n, 1)))[1]
        if err == _PARDISO_NOT_POSDEF:
            raise NotPositiveDefinite("PARDISO: the matrix is not positive definite (error -4)")
        if err:
            raise RuntimeError(f"PARDISO numeric factorisation failed (error {err})")

    def solve(self, b):
        x, err = self._call(33, np.asfortranarray(b))  # (n, k), column-major
        if err:
            raise RuntimeError(f"PARDISO solve failed (error {err})")
        return x

    def __del__(self):
        # at interpreter exit the process frees the memory, and the call's imports may be gone
        if getattr(self, "_alive", False) and _PARDISO is not None and not _EXITING:
            self._alive = False
            self._call(-1, np.zeros((self.n, 1)))  # release the handle's memory


_EXITING = False


@atexit.register
def _exiting():
    global _EXITING
    _EXITING = True


class _SuperLU:
    """SuperLU in symmetric mode on the full matrix: minimum degree on A^T + A, diagonal
    pivots only (diag_pivot_thresh 0), so P A P^T = L U with U = D L^T when the row and
    column permutations agree, and A is positive definite iff every entry of D is > 0."""

    def __init__(self, indptr, indices, n):
        self._low = sp.csc_matrix((np.ones(indices.size), indices, indptr), shape=(n, n))
        self._lu = None

    def factorize(self, data):
        self._lu = None
        self._low.data[:] = data
        full = sp.csc_matrix(self._low + sp.tril(self._low, k=-1).T)
        try:
            lu = spla.splu(full, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))
        except RuntimeError as exc:  # exactly singular
            raise NotPositiveDefinite(f"SuperLU: {exc}") from exc
        d = lu.U.diagonal()
        if not np.array_equal(lu.perm_r, lu.perm_c):
            raise NotPositiveDefinite("SuperLU took an off-diagonal pivot (a zero diagonal pivot)")
        if not (np.all(np.isfinite(d)) and d.min() > 0.0):
            raise NotPositiveDefinite(f"SuperLU: {int(np.sum(~(d > 0)))} non-positive pivots")
        self._lu = lu

    def solve(self, b):
        return self._lu.solve(b)


class SpdFactor:
    """Cholesky factor of symmetric positive definite matrices sharing one sparsity pattern.

    pattern: the lower triangle (n, n) as CSC with sorted indices (``lower_pattern``);
    its values are not used.  ``factorize(data)`` takes the lower triangle's values in
    that CSC order (``data`` of a matrix with this pattern) and raises
    ``NotPositiveDefinite`` for a matrix that is not positive definite (the factor is then
    invalid until the next successful ``factorize``).  The backend is fixed when the
    factor is made (``BACKEND`` / ``USE_PARDISO``); ``self.backend`` names it.
    supernodal=False asks for the cheapest solves rather than the cheapest factorisation
    (a system factorised once and solved many times, like the Laplacian's): SuperLU, whose
    solves cost 2.4 ms (median wall) against PARDISO's 10.5 ms on the coarse skin's
    Laplacian (n 1973, 3 right-hand sides) and tie on the standard one (n 7767: 32 / 28 ms).
    """

    def __init__(self, pattern, supernodal=True):
        p = sp.csc_matrix(pattern)
        if p.shape[0] != p.shape[1]:
            raise ValueError(f"matrix must be square, got {p.shape}")
        self.shape = p.shape
        n = p.shape[0]
        self.indptr, self.indices = p.indptr.copy(), p.indices.copy()
        self.nnz = self.indices.size
        self._valid = False
        self.backend = "pardiso" if (USE_PARDISO and HAVE_PARDISO and supernodal) else "superlu"
        # a positive definite matrix has every diagonal entry > 0, so a pattern without one
        # never holds one (and PARDISO needs the diagonal stored)
        col = np.repeat(np.arange(n), np.diff(self.indptr))
        self._diagonal_complete = np.unique(self.indices[self.indices == col]).size == n
        if n == 0 or not self._diagonal_complete:
            self.backend = "superlu"
        self._f = (_Pardiso if self.backend == "pardiso" else _SuperLU)(self.indptr, self.indices, n)

    @classmethod
    def of(cls, a, supernodal=True):
        """Factor of the full symmetric sparse matrix ``a``; raises NotPositiveDefinite."""
        low = lower_pattern(a)
        f = cls(low, supernodal)
        f.factorize(low.data)
        return f

    def factorize(self, data):
        """Numeric factorisation for the lower-triangle values ``data`` (nnz,); raises NotPositiveDefinite."""
        data = np.asarray(data, dtype=float)
        if data.shape != (self.nnz,):
            raise ValueError(f"need {self.nnz} values for the pattern, got shape {data.shape}")
        self._valid = False
        if not self._diagonal_complete:
            raise NotPositiveDefinite("the pattern has no entry for some diagonal element")
        self._f.factorize(data)
        self._valid = True
        return self

    def solve(self, b):
        """x with A x = b, b (n,) or (n, k)."""
        if not self._valid:
            raise RuntimeError("no valid factorisation: call factorize() first")
        b = np.asarray(b, dtype=float)
        return np.asarray(self._f.solve(b.reshape(b.shape[0], -1))).reshape(b.shape)


def solve_spd(a, b):
    """x with A x = b for a symmetric positive definite sparse A (n, n), b (n,) or (n, k).

    Raises NotPositiveDefinite when A is not positive definite (either backend).
    """
    return SpdFactor.of(a).solve(b)


def solve_symmetric(a, b):
    """x with A x = b for a symmetric (possibly indefinite) sparse A, by SuperLU."""
    return spla.splu(sp.csc_matrix(a)).solve(np.asarray(b, dtype=float))
