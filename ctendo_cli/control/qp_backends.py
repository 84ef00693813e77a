"""QP solver back ends with a fixed problem structure, built once per run and updated per tick.

Every back end solves the same problem in the same form::

    min  1/2 x' H x + f' x
    s.t. A_eq x  = b_eq          (m_eq rows)
         G x    <= h             (m_in rows; a row with h >= INF is inactive)
         lb <= x <= ub

with fixed sizes (n, m_eq, m_in) so the structure never changes between ticks.

- ``clarabel``: the interior-point solver called directly. ``qpsolvers`` converts dense
  matrices on every call (about 2.7 ms for this size); here the CSC pattern is fixed
  (every entry of H's upper triangle, A_eq, G and the bound rows is stored, zeros
  included) and ``DefaultSolver.update(P=, q=, A=, b=)`` replaces only the values.
- ``daqp``: the active-set solver through ``daqp.Model`` (workspace allocated once,
  ``update`` per tick), warm-started from the previous active set.
- ``proxqp``, ``osqp``, ``quadprog``: through :func:`qpsolvers.solve_qp` with the inactive
  rows dropped (those libraries rebuild per call anyway).
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass

import numpy as np

INF = 1.0e20  # "no bound" for rows and variables (finite: clarabel wants finite data)


@dataclass
class QpSolution:
    """Result of one solve: ``ok`` only when the solver reports an optimal point."""

    ok: bool
    x: np.ndarray | None
    status: str
    solve_time_s: float


class QpBackend:
    """Base class: ``setup`` once with the sizes, ``solve`` each tick with new data."""

    name = "base"

    def __init__(self, n: int, m_eq: int, m_in: int):
        self.n, self.m_eq, self.m_in = n, m_eq, m_in

    def solve(self, H: np.ndarray, f: np.ndarray, A_eq: np.ndarray, b_eq: np.ndarray,
              G: np.ndarray, h: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> QpSolution:
        raise NotImplementedError

    def _check(self, x: np.ndarray | None, status: str, t0: float, G, h, A_eq, b_eq, lb, ub,
               *, tol: float = 1e-5) -> QpSolution:
        """Accept a solution only if it is finite and satisfies the constraints (to ``tol``)."""
        dt = time.perf_counter() - t0
        if x is None or not np.all(np.isfinite(x)):
            return QpSolution(False, None, status, dt)
        viol = max(0.0, float(np.max(G @ x - h, initial=0.0)),
                   float(np.max(np.abs(A_eq @ x - b_eq), initial=0.0)),
                   float(np.max(lb - x, initial=0.0)), float(np.max(x - ub, initial=0.0)))
        scale = 1.0 + float(np.max(np.abs(b_eq), initial=0.0))
        if viol > tol * scale:
            return QpSolution(False, None, f"{status}; constraint violation {viol:.2e}", dt)
        return QpSolution(True, np.asarray(x, dtype=float), status, dt)


class ClarabelBackend(QpBackend):
    """Clarabel called directly, fixed CSC sparsity, ``update`` of values only."""

    name = "clarabel"

    def __init__(self, n: int, m_eq: int, m_in: int):
        super().__init__(n, m_eq, m_in)
        import clarabel
        import scipy.sparse as sp

        self._clarabel = clarabel
        iu = np.triu_indices(n)
        # P: dense upper triangle stored column by column (CSC order).
        P = sp.csc_matrix((np.ones(len(iu[0])), iu), shape=(n, n))
        P.sort_indices()
        # A = [A_eq; G; I; -I] with every entry stored (dense blocks), explicit ones for bounds.
        m = m_eq + m_in + 2 * n
        rows, cols = np.meshgrid(np.arange(m_eq + m_in), np.arange(n), indexing="ij")
        r = np.concatenate([rows.ravel(), m_eq + m_in + np.arange(n), m_eq + m_in + n + np.arange(n)])
        c = np.concatenate([cols.ravel(), np.arange(n), np.arange(n)])
        A = sp.csc_matrix((np.ones(len(r)), (r, c)), shape=(m, n))
        A.sort_indices()
        # map: CSC data position -> (row, col), to scatter new dense values into .data
        self._A_rows, self._A_cols = self._csc_coords(A)
        self._P_rows, self._P_cols = self._csc_coords(P)
        self._P_struct, self._A_struct = P, A
        self._m = m
        self._cones = [clarabel.ZeroConeT(m_eq), clarabel.NonnegativeConeT(m_in + 2 * n)]
        s = clarabel.DefaultSettings()
        s.verbose = False
        s.presolve_enable = False  # keeps the structure fixed so updates are allowed
        s.max_iter = 100
        self._settings = s
        self._solver = None
        self._bigA = np.zeros((m, n))

    @staticmethod
    def _csc_coords(M) -> tuple[np.ndarray, np.ndarray]:
        cols = np.repeat(np.arange(M.shape[1]), np.diff(M.indptr))
        return M.indices.copy(), cols

    def _data(self, H, A_full):
        return H[self._P_rows, self._P_cols], A_full[self._A_rows, self._A_cols]

    def solve(self, H, f, A_eq, b_eq, G, h, lb, ub) -> QpSolution:
        t0 = time.perf_counter()
        n, me, mi = self.n, self.m_eq, self.m_in
        # Clarabel needs finite, moderate data: an inactive row becomes 0 x <= 1.
        on_h, on_ub, on_lb = h < INF, ub < INF, lb > -INF
        A_full = self._bigA
        A_full[:me] = A_eq
        A_full[me:me + mi] = np.where(on_h[:, None], G, 0.0)
        A_full[me + mi:me + mi + n] = np.diag(on_ub.astype(float))
        A_full[me + mi + n:] = -np.diag(on_lb.astype(float))
        b = np.concatenate([b_eq, np.where(on_h, h, 1.0), np.where(on_ub, ub, 1.0),
                            np.where(on_lb, -lb, 1.0)])
        Pdata, Adata = self._data(H, A_full)
        try:
            if self._solver is None:
                import scipy.sparse as sp

                P = sp.csc_matrix((Pdata, self._P_struct.indices, self._P_struct.indptr),
                                  shape=(n, n))
                A = sp.csc_matrix((Adata, self._A_struct.indices, self._A_struct.indptr),
                                  shape=(self._m, n))
                self._solver = self._clarabel.DefaultSolver(P, f.astype(float), A, b,
                                                            self._cones, self._settings)
            else:
                self._solver.update(P=Pdata, q=f.astype(float), A=Adata, b=b)
            res = self._solver.solve()
        except Exception as exc:  # solver raised: report as a failed solve, never move
            return QpSolution(False, None, f"clarabel error: {exc}", time.perf_counter() - t0)
        status = str(res.status)
        if status not in ("Solved", "AlmostSolved"):
            return QpSolution(False, None, status, time.perf_counter() - t0)
        return self._check(np.asarray(res.x), status, t0, G, h, A_eq, b_eq, lb, ub, tol=1e-4)


class DaqpBackend(QpBackend):
    """DAQP through a persistent ``daqp.Model`` workspace; simple bounds first, then rows."""

    name = "daqp"

    def __init__(self, n: int, m_eq: int, m_in: int):
        super().__init__(n, m_eq, m_in)
        import daqp

        self._daqp = daqp
        self._model = None
        self._sense = np.concatenate([np.zeros(n), np.full(m_eq, 5), np.zeros(m_in)]).astype(np.int32)
        self._A = np.zeros((m_eq + m_in, n))
        self._lam = None

    def solve(self, H, f, A_eq, b_eq, G, h, lb, ub) -> QpSolution:
        t0 = time.perf_counter()
        me = self.m_eq
        A = self._A
        A[:me] = A_eq
        A[me:] = G
        big = 1e30  # DAQP's infinity
        bu = np.concatenate([np.where(ub >= INF, big, ub), b_eq, np.where(h >= INF, big, h)])
        bl = np.concatenate([np.where(lb <= -INF, -big, lb), b_eq, np.full(self.m_in, -big)])
        H = np.ascontiguousarray(H, dtype=float)
        f = np.ascontiguousarray(f, dtype=float)
        try:
            if self._model is None:
                self._model = self._daqp.Model()
                self._model.setup(H, f, np.ascontiguousarray(A), bu, bl, self._sense.copy())
            else:
                self._model.update(H=H, f=f, A=np.ascontiguousarray(A), bupper=bu, blower=bl)
            x, _fval, flag, _info = self._model.solve()
        except Exception as exc:
            return QpSolution(False, None, f"daqp error: {exc}", time.perf_counter() - t0)
        if flag not in (1, 2):  # 1 optimal, 2 soft-optimal
            return QpSolution(False, None, f"daqp exitflag {flag}", time.perf_counter() - t0)
        return self._check(np.asarray(x), "optimal", t0, G, h, A_eq, b_eq, lb, ub, tol=1e-5)


class QpsolversBackend(QpBackend):
    """Any solver :mod:`qpsolvers` knows, one call per tick, inactive rows dropped."""

    def __init__(self, n: int, m_eq: int, m_in: int, solver: str):
        super().__init__(n, m_eq, m_in)
        import qpsolvers

        if solver not in qpsolvers.available_solvers:
            raise ValueError(f"QP solver {solver!r} is not installed "
                             f"(available: {', '.join(qpsolvers.available_solvers)})")
        self._qpsolvers = qpsolvers
        self.name = solver
        self._kw = {"osqp": {"eps_abs": 1e-6, "eps_rel": 1e-6, "polish": True, "max_iter": 20000, "verbose": False},
                    "proxqp": {"eps_abs": 1e-9}}.get(solver, {})

    def solve(self, H, f, A_eq, b_eq, G, h, lb, ub) -> QpSolution:
        t0 = time.perf_counter()
        active = h < INF
        Ga, ha = (G[active], h[active]) if np.any(active) else (None, None)
        try:
            with warnings.catch_warnings():  # osqp: "converted to csc" on every call
                warnings.simplefilter("ignore")
                x = self._qpsolvers.solve_qp(H, f, Ga, ha, A_eq, b_eq, lb, ub,
                                             solver=self.name, **self._kw)
        except Exception as exc:
            return QpSolution(False, None, f"{self.name} error: {exc}", time.perf_counter() - t0)
        tol = 1e-4 if self.name == "osqp" else 1e-5
        return self._check(x, "solved" if x is not None else "no solution", t0, G, h, A_eq, b_eq,
                           lb, ub, tol=tol)


def make_backend(solver: str, n: int, m_eq: int, m_in: int) -> QpBackend:
    """The back end for ``solver`` (clarabel and daqp direct, the rest through qpsolvers)."""
    if solver == "clarabel":
        return ClarabelBackend(n, m_eq, m_in)
    if solver == "daqp":
        return DaqpBackend(n, m_eq, m_in)
    return QpsolversBackend(n, m_eq, m_in, solver)


def available_solvers() -> list[str]:
    """Solvers usable with :func:`make_backend` on this installation."""
    import qpsolvers

    return [s for s in ("clarabel", "daqp", "proxqp", "osqp", "quadprog")
            if s in qpsolvers.available_solvers]
