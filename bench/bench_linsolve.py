"""Sparse SPD solver benchmark: which Cholesky backs ``linsolve.SpdFactor`` (issue 12, Build 4).

Writes results/bench/linsolve.csv and linsolve.png (or --out): one row per (system, backend)
with the cold analyse+factor time, the numeric refactorisation time on the same pattern (what
a Newton iteration pays), the solve time, the relative residual ||A x - b|| / ||b||, and
whether the backend reports an indefinite matrix (the shell's Newton switches to its
projected Hessian on ``NotPositiveDefinite``).  Times are the minimum over repeats, wall
(``perf_counter``) and CPU (``process_time``, all threads of this process); the machine is
shared, so the load average is recorded with every row.

Systems (the real matrices):

* ``shell_<mesh>``: K_ff of the shell on the shoulder skin, free dofs (vertices and mid-edge
  angles) with the rods and clamped vertices held, element-projected (PSD stand-in, SPD on
  the free dofs) at the Laplacian start of a 5 mm / 20 mm command; one right-hand side;
* ``laplacian_<mesh>``: the Laplacian deformer's L^T L + w^2 C^T C on the skin surface;
  three right-hand sides (x, y, z).

Indefiniteness is tested on K_ff with its largest diagonal entry negated (certainly
indefinite: e_i^T A e_i < 0) and on the exact (unprojected) Hessian at the same state, whose
negative-eigenvalue count is reported by PARDISO's symmetric-indefinite inertia when available.

Candidates (each skipped with a note when its package is missing): ``linsolve.SpdFactor``
on its PARDISO backend (the ``mkl`` wheel through ctypes, SPD Cholesky, error -4 on a
non-positive pivot) and on its SuperLU fallback (symmetric mode, the sign check of U's
diagonal); PARDISO symmetric indefinite with its inertia; pypardiso's own interface (LU);
CHOLMOD from the cvxopt wheel (supernodal LL', simplicial LDL' with the D check) and
through scikit-sparse (Debian's libcholmod); SciPy SuperLU with COLAMD and partial
pivoting (the old fallback).  cvxopt, scikit-sparse and pypardiso are not dependencies of
the project (cvxopt and CHOLMOD's Supernodal module are GPL): install them by hand to
measure them.  PARDISO runs on the threads linsolve loaded it with
(``MANNEQUIN_PARDISO_THREADS``, default 1).
"""

from __future__ import annotations

import argparse
import csv
import os
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from mannequin.physics import linsolve
from mannequin.physics.linsolve import NotPositiveDefinite, lower_pattern

COLUMNS = [
    "system",
    "n",
    "nnz_lower",
    "backend",
    "available",
    "analyse_factor_s",
    "analyse_factor_cpu_s",
    "refactor_s",
    "refactor_cpu_s",
    "solve_s",
    "solve_cpu_s",
    "residual",
    "detects_indefinite",
    "exact_hessian_says",
    "note",
    "load_avg",
]


# -- candidates: analyse(low) in the constructor, factorize(data) (raises NotPositiveDefinite), solve(b) --
class CvxoptCholmod:
    """CHOLMOD from the cvxopt wheel: supernodal LL' (raises on a non-positive pivot), or
    simplicial LDL' (accepts negative pivots: D is checked with one diagonal solve)."""

    def __init__(self, low, supernodal=True):
        import cvxopt
        import cvxopt.cholmod as ch

        self._cvx, self._ch = cvxopt, ch
        n = low.shape[0]
        col = np.repeat(np.arange(n), np.diff(low.indptr))
        self._m = cvxopt.spmatrix(
            cvxopt.matrix(np.ones(low.nnz)),
            cvxopt.matrix(low.indices.astype(int)),
            cvxopt.matrix(col.astype(int)),
            size=low.shape,
        )
        self._supernodal = supernodal
        ch.options["supernodal"] = 2 if supernodal else 0
        self._sym = ch.symbolic(self._m)
        self._ones = np.ones(n)

    def factorize(self, data):
        self._ch.options["supernodal"] = 2 if self._supernodal else 0
        self._m.V = self._cvx.matrix(data)
        try:
            self._ch.numeric(self._m, self._sym)
        except ArithmeticError as exc:
            raise NotPositiveDefinite(str(exc)) from exc
        if not self._supernodal:
            dinv = self._cvx.matrix(self._ones)
            self._ch.solve(self._sym, dinv, sys=6)
            dinv = np.array(dinv).ravel()
            if not (np.all(np.isfinite(dinv)) and dinv.min() > 0):
                raise NotPositiveDefinite("LDL' has a non-positive pivot")

    def solve(self, b):
        rhs = self._cvx.matrix(np.asarray(b, float).reshape(b.shape[0], -1))
        self._ch.solve(self._sym, rhs)
        return np.array(rhs).reshape(b.shape)


class SksparseCholmod:
    """CHOLMOD through scikit-sparse (Debian's libcholmod3): supernodal LL' raises on a
    non-positive pivot; simplicial is LDL', checked by the signs of D."""

    def __init__(self, low, supernodal=True):
        from sksparse import cholmod as skc

        self._skc = skc
        self._low = low.copy()
        self._supernodal = supernodal
        self._f = skc.analyze(self._low, mode="supernodal" if supernodal else "simplicial")

    def factorize(self, data):
        self._low.data[:] = data
        try:
            self._f.cholesky_inplace(self._low)
        except self._skc.CholmodNotPositiveDefiniteError as exc:
            raise NotPositiveDefinite(str(exc)) from exc
        if not self._supernodal:
            d = self._f.D()
            if not (np.all(np.isfinite(d)) and d.min() > 0):
                raise NotPositiveDefinite("LDL' has a non-positive pivot")

    def solve(self, b):
        return self._f.solve_A(np.asarray(b, float))


class MklPardiso:
    """MKL PARDISO through linsolve's library handle, symmetric indefinite (mtype -2,
    Bunch-Kaufman pivoting, perturbation 1e-8): the inertia (iparm 22/23) says whether the
    matrix is positive definite.  linsolve's own PARDISO backend is the SPD Cholesky
    (mtype 2), which reports a non-positive pivot as error -4."""

    def __init__(self, low, mtype=-2):
        self.n = low.shape[0]
        self.mtype = int(mtype)
        self._ia = np.ascontiguousarray(low.indptr, dtype=np.int32)
        self._ja = np.ascontiguousarray(low.indices, dtype=np.int32)
        self._a = np.ones(low.nnz)
        self.pt = np.zeros(64, dtype=np.int64)
        self.iparm = np.zeros(64, dtype=np.int32)
        ip = self.iparm
        ip[0] = 1  # not the defaults: the entries below are set
        ip[1] = 2  # METIS nested dissection
        ip[9] = 8  # pivot perturbation 1e-8 (symmetric types)
        ip[20] = 1  # Bunch-Kaufman pivoting (mtype -2)
        ip[34] = 1  # zero-based ia / ja
        self._perm = np.zeros(1, dtype=np.int32)
        self._alive = True
        self._phase(11, np.zeros((self.n, 1)))

    def _phase(self, phase, b):
        return linsolve.pardiso_call(self.pt, self.mtype, phase, self._a, self._ia, self._ja, self._perm, self.iparm, b)

    def factorize(self, data):
        self._a[:] = data
        _, err = self._phase(22, np.zeros((self.n, 1)))
        if err != 0:
            raise RuntimeError(f"PARDISO error {err}")
        if self.iparm[22] > 0 or self.iparm[21] < self.n:
            raise NotPositiveDefinite(
                f"PARDISO inertia: {self.iparm[22]} negative, {self.n - self.iparm[21] - self.iparm[22]} zero pivots"
            )

    def inertia(self):
        """(positive, negative) pivots of the last factorisation."""
        return int(self.iparm[21]), int(self.iparm[22])

    def solve(self, b):
        b = np.asarray(b, float)
        x, err = self._phase(33, np.asfortranarray(b.reshape(self.n, -1)))
        if err != 0:
            raise RuntimeError(f"PARDISO error {err}")
        return np.ascontiguousarray(x).reshape(b.shape)

    def __del__(self):
        if getattr(self, "_alive", False):
            self._alive = False
            self._phase(-1, np.zeros((self.n, 1)))


class PypardisoApi:
    """pypardiso's own interface as documented: ``PyPardisoSolver().factorize(A)`` then
    ``solve(A, b)`` on the full matrix, real nonsymmetric LU (mtype 11), analysis repeated
    in every factorize, no definiteness test."""

    def __init__(self, low):
        from pypardiso import PyPardisoSolver

        self._s = PyPardisoSolver()
        self._low = low.copy()

    def factorize(self, data):
        self._low.data[:] = data
        self._a = sp.csr_matrix(self._low + sp.tril(self._low, k=-1).T)
        self._s.factorize(self._a)

    def solve(self, b):
        return self._s.solve(self._a, np.asarray(b, float))


class SuperLU:
    """SciPy SuperLU on the full symmetric matrix (no separate symbolic phase).

    symmetric=False: COLAMD with partial pivoting, which cannot tell an indefinite matrix;
    symmetric=True: minimum degree on A^T + A, diagonal pivots (SymmetricMode,
    diag_pivot_thresh 0), so U = D L^T and the signs of U's diagonal are the inertia."""

    def __init__(self, low, symmetric=False):
        self._low = low.copy()
        self._symmetric = symmetric

    def factorize(self, data):
        self._low.data[:] = data
        full = sp.csc_matrix(self._low + sp.tril(self._low, k=-1).T)
        if not self._symmetric:
            self._lu = spla.splu(full)
            return
        self._lu = spla.splu(full, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))
        d = self._lu.U.diagonal()
        if not (np.array_equal(self._lu.perm_r, self._lu.perm_c) and np.all(np.isfinite(d)) and d.min() > 0):
            raise NotPositiveDefinite("SuperLU: a non-positive or off-diagonal pivot")

    def solve(self, b):
        return self._lu.solve(np.asarray(b, float))


class Shipped:
    """``linsolve.SpdFactor`` as in the product, on its fast backend (PARDISO when MKL is
    installed) or forced onto its SuperLU fallback."""

    def __init__(self, low, fallback=False):
        saved = linsolve.USE_PARDISO
        linsolve.USE_PARDISO = saved and not fallback
        try:
            self._f = linsolve.SpdFactor(low)
        finally:
            linsolve.USE_PARDISO = saved

    def factorize(self, data):
        self._f.factorize(data)

    def solve(self, b):
        return self._f.solve(b)


def _pardiso_threads():
    return int(os.environ.get("MANNEQUIN_PARDISO_THREADS", "1"))


def candidates():
    """(name, factory(low), module that must import) of every backend measured."""
    t = _pardiso_threads()
    pardiso = f"{t} thread{'s' if t > 1 else ''}" + (" (sequential layer)" if t == 1 else "")
    return [
        (f"linsolve: MKL PARDISO SPD (mtype 2), {pardiso}", Shipped, "mkl"),
        ("linsolve: SuperLU symmetric mode + U diagonal", lambda low: Shipped(low, fallback=True), "scipy"),
        (f"MKL PARDISO indefinite (mtype -2) + inertia, {pardiso}", MklPardiso, "mkl"),
        ("pypardiso API (mtype 11 LU, analysis every factorize)", PypardisoApi, "pypardiso"),
        ("cvxopt CHOLMOD supernodal", lambda low: CvxoptCholmod(low, True), "cvxopt"),
        ("cvxopt CHOLMOD simplicial (LDL' + D check)", lambda low: CvxoptCholmod(low, False), "cvxopt"),
        ("scikit-sparse CHOLMOD supernodal", lambda low: SksparseCholmod(low, True), "sksparse"),
        ("scikit-sparse CHOLMOD simplicial (LDL' + D check)", lambda low: SksparseCholmod(low, False), "sksparse"),
        ("SciPy SuperLU COLAMD (partial pivoting)", lambda low: SuperLU(low, False), "scipy"),
    ]


def _available(module):
    if module == "mkl":
        return linsolve.HAVE_PARDISO
    try:
        __import__(module)
        return True
    except ImportError:
        return False


def exact_inertia(low):
    """(positive, negative) eigenvalue counts of the symmetric matrix with lower triangle ``low``
    (PARDISO's Bunch-Kaufman inertia, else SuperLU in symmetric mode), or None."""
    if linsolve.HAVE_PARDISO:
        f = MklPardiso(low)
        try:
            f.factorize(low.data)
        except NotPositiveDefinite:
            pass
        return f.inertia()
    lu = spla.splu(
        sp.csc_matrix(low + sp.tril(low, k=-1).T),
        permc_spec="MMD_AT_PLUS_A",
        diag_pivot_thresh=0.0,
        options=dict(SymmetricMode=True),
    )
    if not np.array_equal(lu.perm_r, lu.perm_c):
        return None
    d = lu.U.diagonal()
    return int((d > 0).sum()), int((d < 0).sum())


def _clock():
    return time.perf_counter(), time.process_time()


def measure(system, a, b, exact=None, reps=5, budget_s=60.0, only=None):
    """Rows (dicts with COLUMNS) for one system: A (n, n) full symmetric, b (n,) or (n, k).

    Round robin: every round times each backend once (a new factor: analyse + factor; then
    a numeric refactorisation; then a solve), so a change of the machine's load between
    rounds falls on all of them; a backend stops after ``budget_s`` of wall time."""
    low = lower_pattern(a)
    indef = low.copy()
    diag = np.flatnonzero(indef.indices == np.repeat(np.arange(low.shape[1]), np.diff(low.indptr)))
    indef.data[diag[np.argmax(indef.data[diag])]] *= -1.0
    exact_low = None if exact is None else lower_pattern(exact)
    exact_note = ""
    if exact_low is not None:
        inert = exact_inertia(exact_low)
        exact_note = "" if inert is None else f"exact Hessian: {inert[1]} negative eigenvalues"
    rows, live = [], []
    for name, make, module in candidates():
        if only and not any(o in name for o in only):
            continue
        row = dict(system=system, n=a.shape[0], nnz_lower=low.nnz, backend=name, available=_available(module))
        if not row["available"]:
            row["note"] = f"{module} not installed"
        else:
            live.append((row, make))
            for k in (
                "analyse_factor_s",
                "analyse_factor_cpu_s",
                "refactor_s",
                "refactor_cpu_s",
                "solve_s",
                "solve_cpu_s",
            ):
                row[k] = float("inf")
            row["_spent"], row["_load"] = 0.0, []
        rows.append(row)
    bn = np.linalg.norm(b)
    for _ in range(reps):
        for row, make in live:
            if row["_spent"] > budget_s:
                continue
            row["_load"].append(os.getloadavg()[0])
            w0, c0 = _clock()
            f = make(low)
            f.factorize(low.data)
            w1, c1 = _clock()
            f.factorize(low.data)
            w2, c2 = _clock()
            x = f.solve(b)
            w3, c3 = _clock()
            for key, (dw, dc) in (
                ("analyse_factor", (w1 - w0, c1 - c0)),
                ("refactor", (w2 - w1, c2 - c1)),
                ("solve", (w3 - w2, c3 - c2)),
            ):
                row[key + "_s"] = min(row[key + "_s"], dw)
                row[key + "_cpu_s"] = min(row[key + "_cpu_s"], dc)
            row["_spent"] += w3 - w0
            row["residual"] = float(np.linalg.norm(a @ x - b) / bn)
            if "detects_indefinite" not in row:
                try:
                    f.factorize(indef.data)
                    row["detects_indefinite"] = False
                except NotPositiveDefinite:
                    row["detects_indefinite"] = True
                if exact_low is not None:
                    g = make(exact_low)
                    try:
                        g.factorize(exact_low.data)
                        row["exact_hessian_says"] = "positive definite"
                    except NotPositiveDefinite:
                        row["exact_hessian_says"] = "not positive definite"
                    del g
                    row["note"] = exact_note
            del f
    for row, _ in live:
        loads = row.pop("_load")
        row.pop("_spent")
        row["load_avg"] = f"{min(loads):.1f}-{max(loads):.1f}"
        print(
            " | ".join(
                f"{k}={row[k]:.3g}" if isinstance(row.get(k), float) else f"{k}={row.get(k, '')}" for k in COLUMNS[3:]
            ),
            flush=True,
        )
    return rows


def skin_systems(mesh):
    """(name, A, b, exact Hessian or None) of the shell K_ff and the Laplacian on one skin mesh."""
    from mannequin.geometry.robot import load_robot
    from mannequin.geometry.skin import build_skin
    from mannequin.physics.shell.scenes import skin_scene
    from mannequin.physics.shell.solver import ShellSolver

    s = ShellSolver(skin_scene(build_skin(mesh), load_robot()))
    q = np.r_[np.full(27, 0.005), 0.02, 0.02]
    m = s.model
    m.set_material(s._material(np.zeros(54)))
    y = m.state(s.laplacian_positions(q))
    g, k = m.gradient_hessian(y, project=True)
    kff = k.tocsr()[s.free][:, s.free].tocsc()
    _, kx = m.gradient_hessian(y, project=False)
    kx = kx.tocsr()[s.free][:, s.free].tocsc()
    lap = s.laplacian
    kl = (lap.lap.T @ lap.lap + lap.weight**2 * (lap.c.T @ lap.c)).tocsc()
    bl = lap.lap.T @ lap.delta + lap.weight**2 * (lap.c.T @ (lap.c @ lap.rest_m))
    return [(f"shell_{mesh}", kff, -g[s.free], kx), (f"laplacian_{mesh}", kl, np.asarray(bl), None)]


def plot(rows, path):
    from mannequin.plotting import pyplot, save

    plt = pyplot()
    systems = list(dict.fromkeys(r["system"] for r in rows))
    names = list(dict.fromkeys(r["backend"] for r in rows if r.get("available")))
    fig, axes = plt.subplots(1, len(systems), figsize=(4.2 * len(systems), 5.5), sharey=True, squeeze=False)
    y = np.arange(len(names))
    for ax, system in zip(axes[0], systems):
        by = {r["backend"]: r for r in rows if r["system"] == system and r.get("available")}
        for off, key, label in (
            (-0.27, "analyse_factor_cpu_s", "analyse+factor"),
            (0.0, "refactor_cpu_s", "refactor"),
            (0.27, "solve_cpu_s", "solve"),
        ):
            v = [by[nm][key] if nm in by else np.nan for nm in names]
            ax.barh(y + off, v, height=0.27, label=label)
        ax.set_xscale("log")
        ax.set_title(f"{system} (n {by[names[0]]['n'] if names[0] in by else '?'})", fontsize=9)
        ax.set_xlabel("CPU time [s] (process_time, min of repeats)")
        for i, nm in enumerate(names):
            if nm in by and by[nm].get("detects_indefinite") is False:
                ax.text(ax.get_xlim()[0], i, " no indefiniteness test", va="center", fontsize=6, color="crimson")
    axes[0][0].set_yticks(y, [n.replace(" (", "\n(") for n in names], fontsize=7)
    axes[0][0].invert_yaxis()
    axes[0][-1].legend(fontsize=7, loc="best")
    loads = [float(v) for r in rows if r.get("available") for v in str(r.get("load_avg", "")).split("-") if v]
    span = f"{min(loads):.1f}-{max(loads):.1f}" if loads else "?"
    fig.suptitle(
        f"SPD backends on the shell's K_ff and the Laplacian (load average {span} during the runs, "
        f"{os.cpu_count()} cores)",
        fontsize=10,
    )
    return save(fig, path)


def main(argv=None, out_dir: str = "results/bench") -> int:
    ap = argparse.ArgumentParser(prog="python -m bench linsolve")
    ap.add_argument("--out", default=out_dir)
    ap.add_argument("--meshes", default="coarse,standard")
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--only", default="", help="comma-separated substrings of backend names")
    args = ap.parse_args(argv)
    rows = []
    only = [o for o in args.only.split(",") if o]
    for mesh in args.meshes.split(","):
        for system, a, b, exact in skin_systems(mesh):
            print(f"=== {system}: n {a.shape[0]}, nnz {a.nnz}, load average {os.getloadavg()}", flush=True)
            rows += measure(system, a, b, exact, reps=args.reps, only=only)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "linsolve.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.4g}" if isinstance(v, float) else v) for k, v in r.items()})
    print(f"wrote {out / 'linsolve.csv'} and {plot(rows, out / 'linsolve.png')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
