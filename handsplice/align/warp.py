"""From a DTW path to a smooth, strictly monotone warp body time -> hand time.

A staircase path would freeze the fingers for a frame and then jump; the warp is a weighted
Whittaker smoother through the path's per-row mean columns, with the user's constraints (and
monotonicity) as hard bounds of the same fit: a pin's effect dies out within the smoother's reach
on either side, and nothing is remapped afterwards."""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import clarabel
from scipy.linalg import solveh_banded
from scipy.sparse import bmat, csc_matrix, diags, triu, vstack
from scipy.sparse.linalg import MatrixRankWarning, spsolve

MIN_SLOPE = 1e-3  # hand samples per body sample: strictly increasing even through a hold


@dataclass(frozen=True)
class Bound:
    """lo <= sum(weights * warp[rows]) <= hi: a knot read at a fractional row (lo == hi: a pin)."""

    rows: np.ndarray
    weights: np.ndarray
    lo: float
    hi: float


def interpolation(position: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows and weights of linear interpolation at a fractional `position` in 0..n-1."""
    position = min(max(float(position), 0.0), n - 1.0)
    r0 = min(int(np.floor(position)), max(n - 2, 0))
    a = position - r0
    if n == 1 or a <= 0.0:
        return np.array([r0]), np.array([1.0])
    return np.array([r0, r0 + 1]), np.array([1.0 - a, a])


def path_to_columns(path: np.ndarray, n_rows: int) -> np.ndarray:
    """Mean matched column of every row (rows the path covers several times get their midpoint)."""
    sums = np.bincount(path[:, 0], weights=path[:, 1], minlength=n_rows)
    counts = np.bincount(path[:, 0], minlength=n_rows)
    return sums / np.maximum(counts, 1)


def confident_fit(columns: np.ndarray, confidence: np.ndarray, stiffness: float,
                  tempo: float | None = None, tempo_weight: float | np.ndarray = 0.0,
                  robust_iterations: int = 0, data_scale: float | None = None,
                  bounds: list[Bound] = (), min_slope: float | np.ndarray = MIN_SLOPE) -> np.ndarray:
    """Warp that follows `columns` where the match is well determined and bends smoothly where it
    is not: a weighted Whittaker smoother,
    argmin_w  sum c_i (w_i - columns_i)^2 + stiffness sum (w_{i+1} - 2 w_i + w_{i-1})^2
                                           + sum t_i (w_{i+1} - w_i - tempo)^2
    subject to every bound (lo <= a linear reading of w <= hi) and w_{i+1} - w_i >= min_slope_i.

    Still or featureless stretches (a pose held in both clips, a quiet lead-in) then take their
    tempo from the confident matches around them, and (with a per-row `tempo_weight` t_i, heavy
    where confidence is low) far from any, the clips' mean tempo. A bound bends the warp only as
    far as the smoother carries it: a few tens of rows where the matches are confident.

    `robust_iterations` reweightings (iteratively reweighted least squares) make both terms
    robust: the curvature penalty tends to |second difference| (L1), so a performer who stops and
    starts again keeps the warp's corners; and with `data_scale` (in columns), matches that stray
    far from the warp lose their pull (Cauchy), so a weak stretch matched to the wrong place
    cannot drag the warp there."""
    n = len(columns)
    columns = np.asarray(columns, dtype=float)
    if n == 1:
        return np.array([min(max(columns[0], max((b.lo for b in bounds), default=-np.inf)),
                             min((b.hi for b in bounds), default=np.inf))])
    c = np.maximum(confidence.astype(float), 1e-9)
    tempo_band, tempo_rhs = np.zeros((3, n)), np.zeros(n)
    if tempo is not None and np.any(np.asarray(tempo_weight) > 0):
        t = np.broadcast_to(np.asarray(tempo_weight, dtype=float), (n,))[:-1]
        tempo_band = _first_difference_normal(t, n)
        tempo_rhs = np.zeros(n)
        tempo_rhs[:-1] -= t * tempo
        tempo_rhs[1:] += t * tempo
    solver = _BoundedSolver(n, bounds, min_slope)
    curvature_weights = np.full(max(n - 2, 0), float(stiffness))
    data = c
    fit = solver.solve(_normal_matrix(data, curvature_weights, tempo_band), data * columns + tempo_rhs)
    for _ in range(robust_iterations):
        if n < 3:
            break
        curvature = np.abs(fit[:-2] - 2 * fit[1:-1] + fit[2:])
        scale = np.median(curvature) + 1e-9
        curvature_weights = stiffness * scale / (curvature + scale)
        data = c if data_scale is None else c / (1.0 + ((fit - columns) / data_scale) ** 2)
        fit = solver.solve(_normal_matrix(data, curvature_weights, tempo_band), data * columns + tempo_rhs)
    return fit


def _first_difference_normal(t: np.ndarray, n: int) -> np.ndarray:
    """D1^T diag(t) D1 in upper banded form (3, n): rows 2nd superdiagonal, 1st, main."""
    band = np.zeros((3, n))
    band[2, :-1] += t
    band[2, 1:] += t
    band[1, 1:] -= t
    return band


def _normal_matrix(data: np.ndarray, w: np.ndarray, extra: np.ndarray) -> np.ndarray:
    """diag(data) + D2^T diag(w) D2 + extra, upper banded (3, n); symmetric positive definite and
    pentadiagonal, so a banded Cholesky solves it in O(n) time and memory."""
    band = extra.copy()
    band[2] += data
    # each second difference k touches x_k, x_k+1, x_k+2 with (1, -2, 1)
    band[2, :-2] += w
    band[2, 1:-1] += 4 * w
    band[2, 2:] += w
    band[1, 1:-1] -= 2 * w  # (k, k+1)
    band[1, 2:] -= 2 * w  # (k+1, k+2)
    band[0, 2:] += w  # (k, k+2)
    return band


class _BoundedSolver:
    """The fit's banded system under its bounds and monotonicity. Usually the unconstrained
    solution already keeps them (a banded Cholesky, O(n)); otherwise the quadratic programme is
    solved by an interior-point method (Clarabel, sparse: the system stays banded), and then made
    exact on the limits it touches."""

    def __init__(self, n: int, bounds, min_slope):
        self.n = n
        self.bounds = list(bounds)
        self.lo = np.array([b.lo for b in bounds], float)
        self.hi = np.array([b.hi for b in bounds], float)
        self.slope = np.broadcast_to(np.asarray(min_slope, float), (max(n - 1, 0),)).copy()
        rows, cols, vals = [], [], []
        for k, b in enumerate(self.bounds):
            rows += [k] * len(b.rows)
            cols += list(np.asarray(b.rows, np.int64))
            vals += list(np.asarray(b.weights, float))
        self.reading = csc_matrix((vals, (rows, cols)), shape=(len(self.bounds), n))

    def _feasible(self, x, tol=1e-7) -> bool:
        v = self.reading @ x
        scale = 1.0 + np.abs(v)
        return bool(np.all(v >= self.lo - tol * scale) and np.all(v <= self.hi + tol * scale)
                    and np.all(np.diff(x) >= self.slope - 1e-9))

    def solve(self, normal: np.ndarray, rhs: np.ndarray) -> np.ndarray:
        pinned = self.lo >= self.hi
        if not pinned.any():
            x = solveh_banded(normal, rhs, lower=False, check_finite=False)
        else:  # the pins alone, as equalities: usually the answer already
            x = self._with_equalities(normal, rhs, 0.0, self.reading[pinned], self.lo[pinned])
        if x is not None and self._feasible(x):
            return x
        return self._programme(normal, rhs)

    def _with_equalities(self, normal, rhs, ridge, C, d) -> np.ndarray | None:
        """The fit with C x = d exactly (a sparse KKT system: banded plus a few rows)."""
        n = self.n
        P = diags([normal[2] + ridge, normal[1, 1:], normal[0, 2:]], [0, 1, 2], shape=(n, n), format="csc")
        P = P + triu(P, 1).T
        K = bmat([[P, C.T], [C, None]], format="csc")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", MatrixRankWarning)
            try:
                x = spsolve(K, np.concatenate([rhs, d]))[:n]
            except (RuntimeError, ValueError):
                return None
        return x if np.all(np.isfinite(x)) else None

    def _programme(self, normal, rhs) -> np.ndarray:
        n = self.n
        scale = float(np.abs(normal[2]).max())
        # a whisper of pull towards the unconstrained fit keeps the programme well conditioned
        # where the data weigh nothing (it moves the answer by ~1e-8 of a column)
        ridge = 1e-8 * scale
        anchor = solveh_banded(normal, rhs, lower=False, check_finite=False)
        P = diags([normal[2] + ridge, normal[1, 1:], normal[0, 2:]], [0, 1, 2], shape=(n, n), format="csc")
        rhs = rhs + ridge * anchor
        pinned = self.lo >= self.hi
        lower = ~pinned & np.isfinite(self.lo)
        upper = ~pinned & np.isfinite(self.hi)
        step = diags([np.ones(n - 1), -np.ones(n - 1)], [0, 1], shape=(n - 1, n), format="csc")
        A = vstack([self.reading[pinned], -self.reading[lower], self.reading[upper], step], format="csc")
        b = np.concatenate([self.lo[pinned], -self.lo[lower], self.hi[upper], -self.slope])
        cones = [clarabel.ZeroConeT(int(pinned.sum())), clarabel.NonnegativeConeT(int(lower.sum() + upper.sum()) + n - 1)]
        cones = [c for c, size in zip(cones, (pinned.sum(), lower.sum() + upper.sum() + n - 1)) if size]
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        settings.tol_feas = settings.tol_gap_abs = settings.tol_gap_rel = 1e-10
        solution = clarabel.DefaultSolver(P / scale, -rhs / scale, A, b, cones, settings).solve()
        x = np.asarray(solution.x)
        if not np.all(np.isfinite(x)) or len(x) != n:
            return np.maximum.accumulate(anchor)
        return self._exact(normal, rhs, x, ridge)

    def _exact(self, normal, rhs, x, ridge) -> np.ndarray:
        """The programme's solution, with the limits it touches met to rounding: the fit solved
        again with those as equalities (a KKT system, banded plus a few rows)."""
        v = self.reading @ x
        touching = (self.lo >= self.hi) | (np.abs(v - self.lo) < 1e-6 * (1 + np.abs(self.lo))) | \
            (np.abs(v - self.hi) < 1e-6 * (1 + np.abs(self.hi)))
        target = np.where(np.abs(v - self.lo) <= np.abs(v - self.hi), self.lo, self.hi)
        flat = np.flatnonzero(np.diff(x) < self.slope + 1e-6)
        n = self.n
        step = diags([-np.ones(n - 1), np.ones(n - 1)], [0, 1], shape=(n - 1, n), format="csr")[flat]
        C = vstack([self.reading[touching], step], format="csc")
        if C.shape[0] == 0:
            return x
        exact = self._with_equalities(normal, rhs, ridge, C, np.concatenate([target[touching], self.slope[flat]]))
        # a degenerate set of touched limits (pins and slope floors saying the same thing): the
        # programme's answer, within its 1e-10 tolerance, stands
        if exact is None or not self._feasible(exact, 1e-6):
            return x
        return exact
