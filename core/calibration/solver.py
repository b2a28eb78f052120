"""Robust Levenberg–Marquardt for bundle adjustment (sparse normal equations, Schur step).

Used by :class:`core.calibration.bundle.Bundle`; independent of the camera model: it takes
a residual function returning consecutive 2-D residual pairs and a sparse Jacobian.

References
----------
Triggs et al., "Bundle adjustment — a modern synthesis" (2000), §4 (robust IRLS weights)
and §6.1 (reduced camera system); Nielsen, "Damping parameter in Marquardt's method" (1999).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError

__all__ = ["DENSE_LIMIT", "LMSolution", "levenberg_marquardt"]

DENSE_LIMIT = 1500  # free parameters up to which the normal equations are solved densely


_LOSSES = {
    "linear": (lambda s: s, lambda s: np.ones_like(s)),
    "soft_l1": (lambda s: 2.0 * (np.sqrt(1.0 + s) - 1.0), lambda s: 1.0 / np.sqrt(1.0 + s)),
    "huber": (lambda s: np.where(s <= 1.0, s, 2.0 * np.sqrt(s) - 1.0),
              lambda s: np.where(s <= 1.0, 1.0, 1.0 / np.sqrt(np.maximum(s, 1.0)))),
    "cauchy": (lambda s: np.log1p(s), lambda s: 1.0 / (1.0 + s)),
}


@dataclass
class LMSolution:
    """Result of :func:`levenberg_marquardt`."""

    x: np.ndarray
    cost: float
    nfev: int
    message: str


def levenberg_marquardt(fun, jac, x0, *, loss: str = "soft_l1", f_scale: float = 1.0,
                        tol: float = 1e-10, max_iter: int = 100, blocks=None) -> LMSolution:
    """Robust Levenberg–Marquardt on 2-D residuals with a sparse Jacobian.

    Minimises ``½ f² Σ_i ρ(‖r_i‖² / f²)`` where ``r_i`` are consecutive pairs of
    ``fun(x)`` (one image point each, so the loss is isotropic in the image) and ``ρ`` one
    of ``linear``, ``soft_l1``, ``huber``, ``cauchy`` (scipy's definitions). Each step
    solves ``(JᵀWJ + λ diag(JᵀWJ)) δ = −JᵀW r`` with ``W = ρ'`` (iteratively reweighted
    Gauss–Newton; Marquardt's scaling), sparse LU (``scipy.sparse.linalg.spsolve``) or a
    dense solve for small problems; with ``blocks`` ``(B, k)`` (columns of independent
    structure blocks — points, poses —, −1 padded) the structure is eliminated first
    (Schur complement on the camera parameters). Stops when the relative decrease of the cost or of the
    step falls below ``tol``.
    """
    from scipy.sparse import diags
    from scipy.sparse.linalg import spsolve

    if loss not in _LOSSES:
        raise InputError(f"unknown loss {loss!r}; use one of {list(_LOSSES)}")
    rho, drho = _LOSSES[loss]
    f2 = float(f_scale) ** 2

    def cost_of(r):
        s = (r[0::2] ** 2 + r[1::2] ** 2) / f2
        return 0.5 * f2 * float(np.sum(rho(s))), s

    x = np.array(x0, float)
    r = fun(x)
    cost, s = cost_of(r)
    lam, nfev, msg = 1e-3, 1, "maximum number of iterations reached"
    for _ in range(max_iter):
        J = jac(x)
        w = np.repeat(drho(s), 2)
        JtW = J.T.multiply(w).tocsr() if hasattr(J, "multiply") else J.T * w
        H = JtW @ J
        g = JtW @ r
        Hd = H.toarray() if hasattr(H, "toarray") and H.shape[0] <= DENSE_LIMIT else H
        dvec = np.asarray(Hd.diagonal()).ravel()
        dvec = np.maximum(dvec, 1e-12 * max(dvec.max(), 1e-300))
        improved = False
        for _ in range(12):
            if isinstance(Hd, np.ndarray):
                try:
                    step = -np.linalg.solve(Hd + np.diag(lam * dvec), g)
                except np.linalg.LinAlgError:
                    lam *= 10.0
                    continue
            elif blocks is not None:
                step = _schur_step(Hd, g, lam * dvec, blocks)
            else:
                step = -spsolve((Hd + diags(lam * dvec)).tocsc(), g)
            if not np.all(np.isfinite(step)):
                lam *= 10.0
                continue
            r_new = fun(x + step)
            nfev += 1
            cost_new, s_new = cost_of(r_new)
            if cost_new <= cost:
                improved = True
                break
            lam *= 10.0
        if not improved:
            msg = "no further decrease of the cost"
            break
        dcost = cost - cost_new
        x = x + step
        r, s = r_new, s_new
        small_step = np.linalg.norm(step) <= tol * (np.linalg.norm(x) + tol)
        cost, lam = cost_new, max(lam / 10.0, 1e-12)
        if dcost <= tol * cost or small_step:
            msg = "converged"
            break
    return LMSolution(x, cost, nfev, msg)


def _schur_step(H, g, damp, blocks):
    """Solve ``(H + diag(damp)) δ = −g`` eliminating the block-diagonal structure part."""
    from scipy.sparse import csr_matrix

    n = H.shape[0]
    valid = blocks >= 0
    s_cols = blocks[valid]
    is_s = np.zeros(n, bool)
    is_s[s_cols] = True
    c_cols = np.flatnonzero(~is_s)
    nb, k = blocks.shape
    bi = np.where(valid, blocks, 0)
    both = valid[:, :, None] & valid[:, None, :]
    block_of = np.repeat(np.arange(nb), valid.sum(axis=1))  # of each entry of s_cols
    pos_of = np.nonzero(valid)[1]
    Hs = H[s_cols][:, s_cols].tocoo()
    B = np.zeros((nb, k, k))
    same = block_of[Hs.row] == block_of[Hs.col]
    B[block_of[Hs.row[same]], pos_of[Hs.row[same]], pos_of[Hs.col[same]]] = Hs.data[same]
    dd = np.where(valid, damp[bi], 1.0)
    B[:, np.arange(k), np.arange(k)] += dd
    Binv = np.linalg.inv(B)
    Binv = np.where(both, Binv, 0.0)
    local = -np.ones(n, np.int64)
    local[s_cols] = np.arange(len(s_cols))
    li = np.where(valid, local[bi], 0)
    lr = np.broadcast_to(li[:, :, None], (nb, k, k))[both]
    lc = np.broadcast_to(li[:, None, :], (nb, k, k))[both]
    Bs = csr_matrix((Binv[both], (lr, lc)), shape=(len(s_cols), len(s_cols)))
    Hc = H[c_cols]
    E = Hc[:, s_cols]
    Hcc = Hc[:, c_cols].toarray() + np.diag(damp[c_cols])
    EB = E @ Bs
    S = Hcc - (EB @ E.T).toarray()
    rhs = -g[c_cols] + EB @ g[s_cols]
    step = np.empty(n)
    dc = np.linalg.solve(S, rhs) if len(c_cols) else np.zeros(0)
    step[c_cols] = dc
    step[s_cols] = Bs @ (-g[s_cols] - E.T @ dc)
    return step
