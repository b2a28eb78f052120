"""Bundle adjustment shared by every calibration method (DLT, plate, ball, stick, linking).

The problem is ``min Σ ρ(‖π_c(X_i) − u_i‖²)`` over the free camera parameters and the free
structure, where ``π_c`` is :meth:`core.camera.Camera.project` (pinhole + Brown–Conrady) and
``ρ`` a robust loss in pixels (scipy's ``soft_l1``/``huber``/``cauchy``/``linear`` with
``f_scale`` in px). It is solved with :func:`scipy.optimize.least_squares` (``method="trf"``,
``x_scale="jac"``) and an analytic sparse Jacobian (one 2 × 21 block per observation:
its camera's 15 parameters and its point's 3 or pose's 6), all computed vectorised — no
Python loop over observations.

Camera parameters (15 per camera)::

    f, a, cx, cy, k1, k2, p1, p2, k3, r1, r2, r3, t1, t2, t3
    fx = f, fy = a f, skew kept from the initial K; (r1, r2, r3) Rodrigues of R.

grouped by name (:data:`GROUPS`): ``focal`` (f), ``aspect`` (a), ``principal_point``
(cx, cy), ``k1``, ``k2``, ``k3``, ``tangential`` (p1, p2), ``extrinsics`` (r, t). Each
camera frees its own set of groups; groups listed in ``shared`` are one parameter for all
cameras (identical lenses).

Structure, of two kinds that can be mixed in one problem:

- *free points* (:meth:`Bundle.add_points`): 3-D points, each observed by any cameras
  (single-marker calibration, triangulated markers);
- *rigid objects* (:meth:`Bundle.add_rigid`): known local coordinates ``(M, 3)`` and a
  6-DoF pose per frame, ``X = R(ω_f) x_m + τ_f`` (plate, wand, L-frame, control object).
  An object whose markers all lie on its local x axis (a wand) has no rotation about that
  axis; its poses use ``ω = (0, ω_y, ω_z)`` (5 DoF).

The gauge (datum) is the caller's: fix a reference pose (``fixed`` poses), known control
points (a rigid object with fixed identity pose), or one camera's extrinsics.

Outlier rejection: after each solve, observations whose residual norm exceeds
``reject_k × σ`` (σ = 1.4826 × median absolute residual component of the inliers, at least
``reject_min_px / reject_k``) are dropped and the problem re-solved, until nothing changes
or ``max_rounds``; :attr:`BundleResult.rejected` lists them (camera, frame, marker,
residual).

References
----------
Triggs, McLauchlan, Hartley, Fitzgibbon, "Bundle adjustment — a modern synthesis",
Vision Algorithms 1999. Karashchuk et al., "Anipose", Cell Reports 2021 (aniposelib).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import coo_matrix

from ..camera.distortion import distort, distortion_coefficient_jacobian
from ..camera.model import Camera, matrix_to_rodrigues, rodrigues_to_matrix
from ..errors import CalibrationError, InputError
from . import solver as _solver
from .rotations import axis_rvec, drot, rodrigues_batch, rot
from .solver import levenberg_marquardt

__all__ = [
    "GROUPS",
    "INTRINSIC_GROUPS",
    "Bundle",
    "BundleResult",
    "levenberg_marquardt",
    "rodrigues_batch",
    "camera_params",
    "camera_from_params",
]

GROUPS: dict[str, tuple[int, ...]] = {
    "focal": (0,),
    "aspect": (1,),
    "principal_point": (2, 3),
    "k1": (4,),
    "k2": (5,),
    "tangential": (6, 7),
    "k3": (8,),
    "extrinsics": (9, 10, 11, 12, 13, 14),
}
INTRINSIC_GROUPS = ("focal", "aspect", "principal_point", "k1", "k2", "tangential", "k3")
N_CAM = 15


def camera_params(cam: Camera) -> np.ndarray:
    """The 15 bundle parameters ``(15,)`` of a :class:`Camera` (see the module docstring)."""
    K = cam.K
    return np.concatenate(
        [[K[0, 0], K[1, 1] / K[0, 0], K[0, 2], K[1, 2]], cam.dist, matrix_to_rodrigues(cam.R), cam.t]
    )


def camera_from_params(template: Camera, p: np.ndarray) -> Camera:
    """A :class:`Camera` like ``template`` (name, size, skew) with the 15 parameters ``p``."""
    K = np.array([[p[0], template.K[0, 1], p[2]], [0.0, p[0] * p[1], p[3]], [0.0, 0.0, 1.0]])
    return template.replace(K=K, dist=p[4:9], R=rodrigues_to_matrix(p[9:12]), t=p[12:15])


@dataclass
class BundleResult:
    """Outcome of :meth:`Bundle.solve`.

    Attributes
    ----------
    cameras : list of Camera
        Adjusted cameras, in the problem's order.
    points : list of (P_k, 3) ndarray
        Adjusted free points, one array per :meth:`Bundle.add_points` block.
    poses : list of (rvecs (F_k, 3), tvecs (F_k, 3))
        Adjusted object poses (object → world) per :meth:`Bundle.add_rigid` block.
    residuals : (N, 2) ndarray
        Reprojection residuals (projected − observed, px) of every observation, rejected
        ones included, in the order they were added.
    inlier : (N,) bool
        False for rejected observations.
    camera, frame, marker : (N,) ndarray
        Per observation: camera index, frame label and marker label (as added).
    xy : (N, 2) ndarray
        The observed pixels.
    rejected : list of dict
        ``{"camera": name, "frame": f, "marker": m, "residual_px": r}`` per rejected one.
    rounds, nfev : int
        Rejection rounds and residual evaluations.
    sigma_px : float
        Robust residual scale of the last round.
    """

    cameras: list
    points: list
    poses: list
    residuals: np.ndarray
    inlier: np.ndarray
    camera: np.ndarray
    frame: np.ndarray
    marker: np.ndarray
    xy: np.ndarray
    rejected: list = field(default_factory=list)
    rounds: int = 0
    nfev: int = 0
    sigma_px: float = float("nan")
    message: str = ""


class Bundle:
    """Builder and solver of one bundle adjustment problem.

    Parameters
    ----------
    cameras : sequence of Camera
        Initial cameras (their order is the camera index used by the observations).
    free : iterable of str or mapping name → iterable of str
        Parameter groups (:data:`GROUPS`) adjusted for every camera, or per camera name
        (cameras not in the mapping are held fixed). Default: ``("extrinsics",)``.
    shared : iterable of str
        Intrinsic groups that are one value common to all cameras whose ``free`` has them
        (initialised with the mean).
    """

    def __init__(
        self,
        cameras: Sequence[Camera],
        *,
        free: Iterable[str] | Mapping[str, Iterable[str]] = ("extrinsics",),
        shared: Iterable[str] = (),
    ):
        self.cameras = list(cameras)
        if not self.cameras:
            raise InputError("a bundle adjustment needs at least one camera")
        names = [c.name for c in self.cameras]
        if isinstance(free, Mapping):
            unknown = sorted(set(free) - set(names))
            if unknown:
                raise InputError(
                    f"free groups given for unknown cameras {unknown}; cameras are {names}"
                )
            self.free = {n: tuple(free.get(n, ())) for n in names}
        else:
            groups = tuple(free)
            self.free = {n: groups for n in names}
        self.shared = tuple(shared)
        for g in {g for gs in self.free.values() for g in gs} | set(self.shared):
            if g not in GROUPS:
                raise InputError(f"unknown parameter group {g!r}; known groups: {list(GROUPS)}")
        if "extrinsics" in self.shared:
            raise InputError("extrinsics cannot be shared between cameras; share intrinsics only")
        self._points: list[np.ndarray] = []
        self._points_fixed: list[np.ndarray] = []
        self._local: list[np.ndarray] = []
        self._poses: list[np.ndarray] = []
        self._poses_fixed: list[np.ndarray] = []
        self._axis_only: list[bool] = []
        self._flip: list[np.ndarray] = []
        self._obs: list[dict] = []

    # --- structure ----------------------------------------------------------------------
    def add_points(self, X0, *, fixed=False) -> int:
        """Add free 3-D points ``(P, 3)`` (``fixed``: bool or ``(P,)`` bool); returns the block id."""
        X0 = np.array(X0, dtype=np.float64)
        if X0.ndim != 2 or X0.shape[1] != 3:
            raise InputError(f"points must have shape (P, 3); got shape {X0.shape}")
        self._points.append(X0)
        self._points_fixed.append(np.broadcast_to(np.asarray(fixed, bool), (len(X0),)).copy())
        return len(self._points) - 1

    def add_rigid(self, local, rvecs, tvecs, *, fixed=False) -> int:
        """Add a rigid object with local coordinates ``(M, 3)`` and poses ``(F, 3)`` + ``(F, 3)``.

        ``fixed`` (bool or ``(F,)`` bool) holds poses constant (e.g. the reference plate pose,
        or known control points with the identity pose). Returns the block id.
        """
        local = np.array(local, dtype=np.float64)
        if local.ndim != 2 or local.shape[1] != 3:
            raise InputError(f"local coordinates must have shape (M, 3); got shape {local.shape}")
        rvecs = np.array(rvecs, dtype=np.float64).reshape(-1, 3)
        tvecs = np.array(tvecs, dtype=np.float64).reshape(-1, 3)
        if len(rvecs) != len(tvecs):
            raise InputError(f"rvecs {rvecs.shape} and tvecs {tvecs.shape} must have equal length")
        axis_only = bool(np.all(np.abs(local[:, 1:]) < 1e-12))
        flip = np.zeros(len(rvecs), bool)
        if axis_only:
            # a rod: rotation about its own axis is not observable; keep only ω_y, ω_z. Poses
            # pointing along −x use the mirrored axis (ω_y, ω_z) = 0 is then +x again, far
            # from the parametrisation's singularity at a half turn
            d = rodrigues_batch(rvecs)[:, :, 0]
            flip = d[:, 0] < 0
            d[flip] *= -1
            rvecs = np.array([axis_rvec(v) for v in d]).reshape(-1, 3)
        self._flip.append(flip)
        self._local.append(local)
        self._poses.append(np.hstack([rvecs, tvecs]))
        self._poses_fixed.append(np.broadcast_to(np.asarray(fixed, bool), (len(rvecs),)).copy())
        self._axis_only.append(axis_only)
        return len(self._local) - 1

    # --- observations ---------------------------------------------------------------------
    def observe_points(self, block, camera, point, xy, *, frame=None, marker=None) -> None:
        """Observations of free points: camera index ``(N,)``, point index ``(N,)``, pixels ``(N, 2)``."""
        self._add_obs(0, block, camera, point, None, xy, frame, marker)

    def observe_rigid(self, block, camera, pose, local_index, xy, *, frame=None, marker=None):
        """Observations of a rigid object: camera ``(N,)``, pose ``(N,)``, marker ``(N,)``, pixels ``(N, 2)``."""
        self._add_obs(1, block, camera, local_index, pose, xy, frame, marker)

    def _add_obs(self, kind, block, camera, index, pose, xy, frame, marker):
        xy = np.asarray(xy, dtype=np.float64)
        if xy.ndim != 2 or xy.shape[1] != 2:
            raise InputError(f"image points must have shape (N, 2); got shape {xy.shape}")
        n = len(xy)
        camera = np.broadcast_to(np.asarray(camera, np.int64), (n,)).copy()
        index = np.broadcast_to(np.asarray(index, np.int64), (n,)).copy()
        pose = np.zeros(n, np.int64) if pose is None else np.broadcast_to(
            np.asarray(pose, np.int64), (n,)).copy()
        size = len(self._points[block]) if kind == 0 else len(self._local[block])
        if n and (camera.min() < 0 or camera.max() >= len(self.cameras)):
            raise InputError(f"camera index out of range 0..{len(self.cameras) - 1}")
        if n and (index.min() < 0 or index.max() >= size):
            raise InputError(f"point/marker index out of range 0..{size - 1}")
        if kind == 1 and n and (pose.min() < 0 or pose.max() >= len(self._poses[block])):
            raise InputError(f"pose index out of range 0..{len(self._poses[block]) - 1}")
        if not np.all(np.isfinite(xy)):
            raise InputError("image points must be finite; drop missing observations instead")
        self._obs.append(dict(kind=kind, block=block, camera=camera, index=index, pose=pose,
                              xy=xy, frame=_labels(frame, n), marker=_labels(marker, n)))

    # --- solving --------------------------------------------------------------------------
    def solve(
        self,
        *,
        loss: str = "soft_l1",
        f_scale: float = 1.0,
        reject_k: float | None = 5.0,
        reject_min_px: float = 0.0,
        max_rounds: int = 4,
        max_nfev: int | None = None,
        tol: float = 1e-10,
        solver: str = "lm",
    ) -> BundleResult:
        """Adjust; reject outliers and re-adjust. Returns a :class:`BundleResult`.

        ``solver="lm"`` (default) is :func:`levenberg_marquardt` on the sparse normal
        equations; ``"trf"`` is :func:`scipy.optimize.least_squares` (robust loss per
        residual component, ``x_scale="jac"``, exact steps up to ``solver.DENSE_LIMIT`` free
        parameters, LSMR beyond). ``reject_k=None`` disables rejection. Raises :class:`CalibrationError` when there
        are no observations or the problem has nothing to adjust.
        """
        if not self._obs:
            raise CalibrationError("no observations were added to the bundle adjustment")
        lay = _Layout(self)
        x = lay.x0.copy()
        inlier = np.ones(lay.n_obs, bool)
        rounds, nfev, sigma, msg = 0, 0, float("nan"), ""
        while True:
            rounds += 1
            if lay.n_free:
                fun = lambda v, m=inlier: lay.residuals(v, m)  # noqa: E731
                jac = lambda v, m=inlier: lay.jacobian(v, m)  # noqa: E731
                if solver == "lm":
                    sol = levenberg_marquardt(fun, jac, x, loss=loss, f_scale=f_scale,
                                              tol=tol, max_iter=max_nfev or 100,
                                              blocks=lay.blocks())
                elif solver == "trf":
                    dense = lay.n_free <= _solver.DENSE_LIMIT
                    sol = least_squares(
                        fun, x, jac=lambda v, d=dense, j=jac: j(v).toarray() if d else j(v),
                        method="trf", loss=loss, f_scale=f_scale, x_scale="jac", ftol=tol,
                        xtol=tol, gtol=tol, max_nfev=max_nfev or 200,
                        tr_solver="exact" if dense else "lsmr",
                        tr_options={} if dense else {"atol": 1e-10, "btol": 1e-10},
                    )
                else:
                    raise InputError(f"unknown solver {solver!r}; use 'lm' or 'trf'")
                x, nfev, msg = sol.x, nfev + sol.nfev, sol.message
            res = lay.residuals(x, None).reshape(-1, 2)
            norm = np.hypot(res[:, 0], res[:, 1])
            good = np.isfinite(norm)
            sigma = 1.4826 * float(np.median(np.abs(res[inlier & good]))) if np.any(
                inlier & good) else float("nan")
            if reject_k is None or rounds >= max_rounds:
                break
            thresh = max(reject_k * sigma, reject_min_px)
            new = good & (norm <= thresh)
            if np.array_equal(new, inlier):
                break
            if new.sum() < 0.5 * lay.n_obs:
                raise CalibrationError(
                    f"outlier rejection would drop {lay.n_obs - new.sum()} of {lay.n_obs} "
                    "observations; the initial estimate is probably wrong — check marker "
                    "identities and camera names"
                )
            inlier = new
        cams, pts, poses = lay.unpack(x)
        rejected = [
            dict(camera=self.cameras[lay.camera[i]].name, frame=_item(lay.frame[i]),
                 marker=_item(lay.marker[i]), residual_px=float(norm[i]))
            for i in np.flatnonzero(~inlier)
        ]
        return BundleResult(cams, pts, poses, res, inlier, lay.camera, lay.frame, lay.marker,
                            lay.xy, rejected, rounds, nfev, sigma, str(msg))


def _labels(values, n) -> np.ndarray:
    if values is None:
        return np.full(n, -1, dtype=object)
    arr = np.empty(n, dtype=object)
    arr[:] = list(np.broadcast_to(np.asarray(values, dtype=object), (n,)))
    return arr


def _item(v):
    return v.item() if hasattr(v, "item") else v


class _Layout:
    """Mapping between the free-parameter vector and the full parameter arrays."""

    def __init__(self, b: Bundle):
        C = len(b.cameras)
        self.templates = b.cameras
        self.cam_full = np.array([camera_params(c) for c in b.cameras])
        cam_idx = -np.ones((C, N_CAM), np.int64)
        n = 0
        shared_cols = {}
        for ci, cam in enumerate(b.cameras):
            for g in b.free[cam.name]:
                for k in GROUPS[g]:
                    if g in b.shared:
                        if k not in shared_cols:
                            shared_cols[k], n = n, n + 1
                        cam_idx[ci, k] = shared_cols[k]
                    else:
                        cam_idx[ci, k], n = n, n + 1
        for k, col in shared_cols.items():
            users = cam_idx[:, k] == col
            self.cam_full[users, k] = self.cam_full[users, k].mean()
        self.cam_idx = cam_idx
        # free points
        self.pt_off, self.pt_idx, pts = [], [], []
        off = 0
        for X, fx in zip(b._points, b._points_fixed, strict=True):
            idx = -np.ones((len(X), 3), np.int64)
            nf = int((~fx).sum())
            idx[~fx] = n + np.arange(3 * nf).reshape(nf, 3)
            n += 3 * nf
            self.pt_off.append(off)
            off += len(X)
            self.pt_idx.append(idx)
            pts.append(X)
        self.pt_full = np.vstack(pts) if pts else np.zeros((0, 3))
        self.pt_idx_all = np.vstack(self.pt_idx) if pts else np.zeros((0, 3), np.int64)
        # rigid poses
        self.pose_off, self.local_off, self.axis_only = [], [], b._axis_only
        poses, locs, pidx = [], [], []
        po = lo = 0
        for local, P, fx, ax in zip(b._local, b._poses, b._poses_fixed, b._axis_only, strict=True):
            idx = -np.ones((len(P), 6), np.int64)
            cols = [1, 2, 3, 4, 5] if ax else [0, 1, 2, 3, 4, 5]
            nf = int((~fx).sum())
            block = -np.ones((nf, 6), np.int64)
            block[:, cols] = n + np.arange(len(cols) * nf).reshape(nf, len(cols))
            idx[~fx] = block
            n += len(cols) * nf
            self.pose_off.append(po)
            self.local_off.append(lo)
            po += len(P)
            lo += len(local)
            poses.append(P)
            locs.append(local)
            pidx.append(idx)
        self.pose_sign = np.where(np.concatenate(b._flip), -1.0, 1.0) if poses else np.ones(0)
        self.pose_full = np.vstack(poses) if poses else np.zeros((0, 6))
        self.pose_idx = np.vstack(pidx) if pidx else np.zeros((0, 6), np.int64)
        self.local_all = np.vstack(locs) if locs else np.zeros((0, 3))
        self.n_free = n
        # observations, concatenated
        kind, cam, gi, gp, xy, fr, mk = [], [], [], [], [], [], []
        for o in b._obs:
            kind.append(np.full(len(o["xy"]), o["kind"]))
            cam.append(o["camera"])
            if o["kind"] == 0:
                gi.append(o["index"] + self.pt_off[o["block"]])
                gp.append(np.zeros(len(o["xy"]), np.int64))
            else:
                gi.append(o["index"] + self.local_off[o["block"]])
                gp.append(o["pose"] + self.pose_off[o["block"]])
            xy.append(o["xy"])
            fr.append(o["frame"])
            mk.append(o["marker"])
        self.kind = np.concatenate(kind)
        self.camera = np.concatenate(cam)
        self.gindex = np.concatenate(gi)
        self.gpose = np.concatenate(gp)
        self.xy = np.vstack(xy)
        self.frame = np.concatenate(fr)
        self.marker = np.concatenate(mk)
        self.n_obs = len(self.xy)
        self.is_rigid = self.kind == 1
        self.skew = np.array([c.K[0, 1] for c in b.cameras])
        self.x0 = self._pack()

    def _pack(self) -> np.ndarray:
        x = np.zeros(self.n_free)
        for full, idx in ((self.cam_full, self.cam_idx), (self.pt_full, self.pt_idx_all),
                          (self.pose_full, self.pose_idx)):
            m = idx >= 0
            x[idx[m]] = full[m]
        return x

    def _full(self, x):
        out = []
        for full, idx in ((self.cam_full, self.cam_idx), (self.pt_full, self.pt_idx_all),
                          (self.pose_full, self.pose_idx)):
            f = full.copy()
            m = idx >= 0
            f[m] = x[idx[m]]
            out.append(f)
        return out

    def residuals(self, x, mask):
        return self.evaluate(x, mask, jac=False)

    def jacobian(self, x, mask):
        return self.evaluate(x, mask, jac=True)

    def evaluate(self, x, mask, *, jac: bool):
        """Residuals ``(2n,)`` or their analytic Jacobian (sparse ``(2n, n_free)``)."""
        cams, pts, poses = self._full(x)
        sel = slice(None) if mask is None else mask
        cam = self.camera[sel]
        n = len(cam)
        rigid = self.is_rigid[sel]
        gi, gp = self.gindex[sel], self.gpose[sel]
        X = np.empty((n, 3))
        X[~rigid] = pts[gi[~rigid]]
        if np.any(rigid):
            Rp = rodrigues_batch(poses[:, :3])[gp[rigid]]
            loc = self.local_all[gi[rigid]] * self.pose_sign[gp[rigid]][:, None]
            X[rigid] = rot(Rp, loc) + poses[gp[rigid], 3:]
        Rc = rodrigues_batch(cams[:, 9:12])[cam]
        Xc = rot(Rc, X) + cams[cam, 12:15]
        z = Xc[:, 2]
        zs = np.where(np.abs(z) < 1e-12, 1e-12, z)
        xn, yn = Xc[:, 0] / zs, Xc[:, 1] / zs
        p = cams[cam]
        f, a, s = p[:, 0], p[:, 1], self.skew[cam]
        k1, k2, p1, p2, k3 = p[:, 4], p[:, 5], p[:, 6], p[:, 7], p[:, 8]
        xd, yd, *dxy = distort(xn, yn, k1, k2, p1, p2, k3, jacobian=jac)
        behind = z <= 0
        if not jac:
            u = f * xd + s * yd + p[:, 2]
            v = f * a * yd + p[:, 3]
            r = np.column_stack([u, v]) - self.xy[sel]
            r[behind] = 1e3  # behind the camera: a large but finite penalty
            return r.ravel()
        A = np.zeros((n, 2, 2))
        A[:, 0, 0], A[:, 0, 1], A[:, 1, 1] = f, s, f * a
        Jd = np.empty((n, 2, 2))
        Jd[:, 0, 0], Jd[:, 0, 1], Jd[:, 1, 1] = dxy
        Jd[:, 1, 0] = Jd[:, 0, 1]
        Jp = np.zeros((n, 2, 3))
        Jp[:, 0, 0] = Jp[:, 1, 1] = 1.0 / zs
        Jp[:, 0, 2], Jp[:, 1, 2] = -xn / zs, -yn / zs
        dXc = A @ Jd @ Jp  # d(u, v) / d X_c
        vals = np.zeros((n, 2, N_CAM + 6))
        vals[:, 0, 0], vals[:, 1, 0] = xd, a * yd
        vals[:, 1, 1] = f * yd
        vals[:, 0, 2] = vals[:, 1, 3] = 1.0
        vals[:, :, 4:9] = A @ distortion_coefficient_jacobian(xn, yn)  # (n, 2, 5)
        vals[:, :, 9:12] = dXc @ drot(Rc, X, cams[cam, 9:12])
        vals[:, :, 12:15] = dXc
        dX = dXc @ Rc  # d(u, v) / d X (world)
        vals[~rigid, :, N_CAM:N_CAM + 3] = dX[~rigid]
        if np.any(rigid):
            dXr = dX[rigid]
            vals[rigid, :, N_CAM:N_CAM + 3] = dXr @ drot(Rp, loc, poses[gp[rigid], :3])
            vals[rigid, :, N_CAM + 3:] = dXr
        vals[behind] = 0.0
        cols = self._columns(mask)
        rows = np.repeat(np.arange(n), cols.shape[1]).reshape(n, -1)
        ok = cols >= 0
        rr = np.concatenate([2 * rows[ok], 2 * rows[ok] + 1])
        cc = np.concatenate([cols[ok], cols[ok]])
        vv = np.concatenate([vals[:, 0][ok], vals[:, 1][ok]])
        return coo_matrix((vv, (rr, cc)), shape=(2 * n, self.n_free)).tocsr()

    def _columns(self, mask):
        """Free-parameter column of each of the 21 Jacobian entries per observation (−1: fixed)."""
        sel = slice(None) if mask is None else mask
        cam = self.camera[sel]
        rigid = self.is_rigid[sel]
        st = np.full((len(cam), 6), -1, np.int64)
        st[~rigid, :3] = self.pt_idx_all[self.gindex[sel][~rigid]]
        st[rigid] = self.pose_idx[self.gpose[sel][rigid]]
        return np.hstack([self.cam_idx[cam], st])

    def blocks(self):
        """Columns ``(B, 6)`` of the free points and poses (−1 padded), for the Schur step."""
        pts = np.hstack([self.pt_idx_all, -np.ones((len(self.pt_idx_all), 3), np.int64)])
        allb = np.vstack([pts, self.pose_idx])
        return allb[np.any(allb >= 0, axis=1)]

    def unpack(self, x):
        cams, pts, poses = self._full(x)
        cameras = [camera_from_params(t, p) for t, p in zip(self.templates, cams, strict=True)]
        points = [pts[o:o + len(idx)] for o, idx in zip(self.pt_off, self.pt_idx, strict=True)]
        out_poses = []
        for i, o in enumerate(self.pose_off):
            end = self.pose_off[i + 1] if i + 1 < len(self.pose_off) else len(poses)
            rv = poses[o:end, :3].copy()
            flipped = self.pose_sign[o:end] < 0
            if np.any(flipped):  # back to the caller's axis: R = R' Rz(π)
                R = rodrigues_batch(rv[flipped]) @ np.diag([-1.0, -1.0, 1.0])
                rv[flipped] = [matrix_to_rodrigues(Ri) for Ri in R]
            out_poses.append((rv, poses[o:end, 3:].copy()))
        return cameras, points, out_poses
