"""Marker pose from ordered dot centres: initial estimate, Levenberg-Marquardt, covariance.

All functions work in *ideal* (undistorted) pixel coordinates: the detector undistorts the
dot centres once with the camera model, so the projection here is the plain pinhole
``u = fx x/z + cx``, ``v = fy y/z + cy`` (thesis eq. 2.2/2.4).

Covariance convention
---------------------
``cov`` (6, 6) is the covariance of the twist ``xi = (omega, v)`` (rotation first, as
:mod:`duav.geometry` and GTSAM's Pose3) of a RIGHT perturbation of the estimate::

    c_T_m_true = c_T_m_hat @ exp_se3(xi),   xi ~ N(0, cov)

i.e. ``xi`` is expressed in the marker frame m. ``cov = sigma^2 (J^T J)^+`` with ``J`` the
(2N, 6) Jacobian of the reprojection residual with respect to ``xi`` at the optimum and
``sigma`` the pixel noise of one centre coordinate. (GTSAM's Pose3 uses the same right
perturbation, so the matrix can be used as a pose-factor noise model as it is.)
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import cv2
import numpy as np

from duav.geometry import make_T

PERMS4 = np.array(list(itertools.permutations(range(4))), dtype=np.int64)  # (24, 4)
_ROT4 = (np.arange(4)[:, None] + np.arange(4)[None, :]) % 4  # row r: 0..3 rotated left by r
_NEXT4 = _ROT4[1]
_T_FRONT = np.array([[1.0, 0, 0, 0], [0, -1.0, 0, 0], [0, 0, -1.0, 1.0], [0, 0, 0, 1.0]])


def project_ideal(c_T_m: np.ndarray, p_m: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pinhole pixel coordinates (N, 2) of marker points ``p_m`` (N, 3) under ``c_T_m``."""
    p_c = p_m @ c_T_m[:3, :3].T + c_T_m[:3, 3]
    z = p_c[:, 2]
    return np.stack([K[0, 0] * p_c[:, 0] / z + K[0, 1] * p_c[:, 1] / z + K[0, 2],
                     K[1, 1] * p_c[:, 1] / z + K[1, 2]], axis=1)


def _skew_t(p_m: np.ndarray) -> np.ndarray:
    """(N, 3, 3) ``[p]x^T`` of each point: ``a @ _skew_t(p)[i] = p_i x a`` for a row ``a``."""
    S = np.zeros((len(p_m), 3, 3))
    S[:, 0, 1], S[:, 0, 2] = p_m[:, 2], -p_m[:, 1]
    S[:, 1, 0], S[:, 1, 2] = -p_m[:, 2], p_m[:, 0]
    S[:, 2, 0], S[:, 2, 1] = p_m[:, 1], -p_m[:, 0]
    return S


def residual_and_jacobian(c_T_m: np.ndarray, p_m: np.ndarray, uv: np.ndarray, K: np.ndarray,
                          skew_t: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Residual ``project - uv`` (2N,) and its Jacobian (2N, 6) w.r.t. a right twist (omega, v).

    Closed form: with ``a`` a row of ``d(u,v)/d p_c @ R`` (the translation block), the rotation
    block of the same row is ``p_m x a`` (``d p_c / d omega = -R [p_m]x``). ``skew_t``:
    :func:`_skew_t` of ``p_m`` when the caller evaluates many poses of the same points.
    """
    R = c_T_m[:3, :3]
    p_c = p_m @ R.T + c_T_m[:3, 3]
    iz = 1.0 / p_c[:, 2:3]  # (N, 1)
    q = p_c[:, :2] * iz  # (N, 2): x/z, y/z
    f = (K[0, 0], K[1, 1])
    r = (q * f + (K[0, 2], K[1, 2]) - uv).ravel()  # x, y per point
    J = np.empty((len(p_m), 2, 6))
    # translation block: f/z (R[row] - (x/z or y/z) R[2])
    a = (R[:2][None, :, :] - q[:, :, None] * R[2][None, None, :]) * (iz * f)[:, :, None]
    J[:, :, 3:] = a
    J[:, :, :3] = a @ (_skew_t(p_m) if skew_t is None else skew_t)
    return r, J.reshape(-1, 6)


def _residual_and_jacobian_reference(c_T_m: np.ndarray, p_m: np.ndarray, uv: np.ndarray,
                                     K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The chain-rule form of :func:`residual_and_jacobian` (kept to test the closed form)."""
    R, t = c_T_m[:3, :3], c_T_m[:3, 3]
    p_c = p_m @ R.T + t
    x, y, z = p_c[:, 0], p_c[:, 1], p_c[:, 2]
    fx, fy = K[0, 0], K[1, 1]
    iz = 1.0 / z
    r = np.empty(2 * len(p_m))
    r[0::2] = fx * x * iz + K[0, 2] - uv[:, 0]
    r[1::2] = fy * y * iz + K[1, 2] - uv[:, 1]
    Jp = np.zeros((len(p_m), 2, 3))
    Jp[:, 0, 0] = fx * iz
    Jp[:, 0, 2] = -fx * x * iz * iz
    Jp[:, 1, 1] = fy * iz
    Jp[:, 1, 2] = -fy * y * iz * iz
    px, py, pz = p_m[:, 0], p_m[:, 1], p_m[:, 2]
    S = np.zeros((len(p_m), 3, 3))
    S[:, 0, 1], S[:, 0, 2] = -pz, py
    S[:, 1, 0], S[:, 1, 2] = pz, -px
    S[:, 2, 0], S[:, 2, 1] = -py, px
    dpc_dw = -np.einsum("ij,njk->nik", R, S)
    JR = Jp @ R
    J = np.concatenate([np.einsum("nij,njk->nik", Jp, dpc_dw), JR], axis=2)
    return r, J.reshape(-1, 6)


@dataclass(frozen=True)
class PoseFit:
    """Result of :func:`refine_lm`: pose (4, 4), residual (2N,), Jacobian (2N, 6), iterations."""

    c_T_m: np.ndarray
    residual: np.ndarray
    J: np.ndarray
    iterations: int
    converged: bool

    @property
    def rms_px(self) -> float:
        """RMS reprojection error per point (Euclidean), px."""
        return float(math.sqrt(2.0 * np.mean(self.residual ** 2)))


def _retract(T: np.ndarray, dx: np.ndarray) -> np.ndarray:
    """``T`` moved by the right twist ``dx`` = (omega, v): ``R exp(omega)``, ``t + R v``.

    Equal to ``T @ exp_se3(dx)`` to first order (same tangent space, so the Jacobian of
    :func:`residual_and_jacobian` and the covariance convention hold); a cheaper retraction for
    the LM steps (``cv2.Rodrigues`` instead of the full SE(3) exponential).
    """
    dR, _ = cv2.Rodrigues(dx[:3].reshape(3, 1))
    out = np.empty((4, 4))
    R = T[:3, :3]
    out[:3, :3] = R @ dR
    out[:3, 3] = T[:3, 3] + R @ dx[3:]
    out[3] = (0.0, 0.0, 0.0, 1.0)
    return out


def _augmented_jacobian(c_T_m: np.ndarray, p_m: np.ndarray, uv: np.ndarray, K: np.ndarray,
                        skew_t: np.ndarray, w2: np.ndarray | None) -> np.ndarray:
    """(2N, 7) ``[J | r]``: :func:`residual_and_jacobian`'s Jacobian and residual side by side
    (rows scaled by ``w2`` (2N,) when given), so that one product ``M = A^T A`` holds the
    normal matrix ``M[:6, :6]``, the gradient ``M[:6, 6]`` and the cost ``M[6, 6]``."""
    R = c_T_m[:3, :3]
    p_c = p_m @ R.T + c_T_m[:3, 3]
    iz = 1.0 / p_c[:, 2:3]  # (N, 1)
    q = p_c[:, :2] * iz  # (N, 2): x/z, y/z
    f = (K[0, 0], K[1, 1])
    out = np.empty((len(p_m), 2, 7))
    a = out[:, :, 3:6]
    np.multiply(R[:2][None, :, :] - q[:, :, None] * R[2][None, None, :],
                (iz * f)[:, :, None], out=a)
    np.matmul(a, skew_t, out=out[:, :, :3])
    out[:, :, 6] = q * f + (K[0, 2], K[1, 2]) - uv
    out = out.reshape(-1, 7)
    if w2 is not None:
        out *= w2[:, None]
    return out


def refine_lm(c_T_m0: np.ndarray, p_m: np.ndarray, uv: np.ndarray, K: np.ndarray,
              max_iter: int = 30, tol: float = 1e-9, step_tol: float = 1e-8,
              weights: np.ndarray | None = None) -> PoseFit:
    """Levenberg-Marquardt on the reprojection error (right-perturbation updates on SE(3)).

    Parameters
    ----------
    c_T_m0 : (4, 4) initial pose.
    p_m : (N, 3) model points; uv : (N, 2) their ideal pixel measurements; K : (3, 3).
    max_iter : at most this many iterations.
    tol : converged when an accepted step lowers the cost by at most this x the cost, or when
        the next (nearly undamped) step is predicted to: that step is then not taken (it would
        move the points by ~sqrt(tol) of the residual RMS).
    step_tol : converged when the step's norm is below this.
    weights : (N,) each point's residual is scaled by it (1 / its sigma) in the cost; the
        returned residual and Jacobian are unweighted.

    Returns
    -------
    PoseFit

    The normal matrix, gradient and cost come from one product of the augmented Jacobian
    ``[J | r]`` (:func:`_augmented_jacobian`).
    """
    T = np.array(c_T_m0, dtype=float)
    p_m = np.asarray(p_m, float)
    S = _skew_t(p_m)
    w2 = None if weights is None else np.repeat(np.asarray(weights, float), 2)
    A = _augmented_jacobian(T, p_m, uv, K, S, w2)
    M = A.T @ A
    cost = float(M[6, 6])
    lam = 1e-3
    converged = False
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007
        H = M[:6, :6].copy()
        g = M[:6, 6]
        d = H.flat[::7].copy()
        H.flat[::7] += lam * (d + 1e-12)
        # 6 x 6: numpy's LAPACK call costs more than the work
        ok, dx = cv2.solve(H, -g[:, None], flags=cv2.DECOMP_LU)
        dx = dx.ravel()
        if not ok or not np.isfinite(dx).all():
            break
        if float(dx @ dx) < step_tol ** 2:
            converged = True
            break
        if lam <= 1e-3 and -float(g @ dx) <= tol * max(cost, 1e-12):
            # a nearly Gauss-Newton step predicted to lower the cost by less than tol: the
            # accepted step before it was the last that mattered
            converged = True
            break
        T_new = _retract(T, dx)
        if T_new[2, 3] <= 0:
            lam *= 10.0
            continue
        A_new = _augmented_jacobian(T_new, p_m, uv, K, S, w2)
        M_new = A_new.T @ A_new
        cost_new = float(M_new[6, 6])
        if cost_new <= cost:
            T, A, M = T_new, A_new, M_new
            done = cost - cost_new <= tol * max(cost, 1e-12)
            cost = cost_new
            lam = max(lam / 10.0, 1e-9)
            if done:
                converged = True
                break
        else:
            lam *= 10.0
            if lam > 1e6:
                converged = True  # no descent possible: at a minimum to numerical precision
                break
    if w2 is None:
        r, J = A[:, 6].copy(), A[:, :6].copy()
    else:
        r, J = A[:, 6] / w2, A[:, :6] / w2[:, None]
    return PoseFit(T, r, J, it, converged)


def covariance_image_noise(J: np.ndarray, sigma_px: np.ndarray, sigma_common_px: float,
                           uv: np.ndarray | None = None, sigma_scale_px: float = 0.0
                           ) -> np.ndarray:
    """Pose covariance (6, 6) of the weighted least-squares fit under an image-noise model.

    Parameters
    ----------
    J : (2N, 6) Jacobian of the (unweighted) residuals, right twist (omega, v).
    sigma_px : (N,) each point's own 1-sigma noise per coordinate [px] (the fit's weights are
        ``1 / sigma_px``).
    sigma_common_px : 1-sigma of a shift shared by every point (per coordinate) [px]: what
        blur, compression and demosaicing move all dots by alike, invisible in the residuals.
    uv : (N, 2) the points [px], needed with ``sigma_scale_px``.
    sigma_scale_px : 1-sigma of a common radial displacement (every point moved away from the
        points' centroid by this x its distance / the RMS distance) [px]: a shared scale
        error (edge contrast, exposure), which the pose reads as range.

    The estimate is ``dx = A r`` with ``A = (J^T W J)^-1 J^T W``; its covariance is
    ``A S A^T`` with ``S = diag(sigma^2) + sigma_c^2 U U^T`` (``U`` (2N, 2): the common shift).
    """
    s2 = np.repeat(np.asarray(sigma_px, float) ** 2, 2)
    JW = J / s2[:, None]
    H = JW.T @ J
    # positive definite (the usual case): its inverse by Cholesky; else the pseudo-inverse
    ok, Hi = cv2.invert(H, flags=cv2.DECOMP_CHOLESKY)
    if not ok:
        Hi = np.linalg.pinv(H)
    # A S_own A^T with A = H^-1 J^T W and W = S_own^-1 is H^-1 itself; the shared shift and
    # scale modes are low-rank: J^T W times each mode (2N,), then H^-1, in one product
    modes = np.empty((6, 3))
    m = 0
    if sigma_common_px > 0:
        modes[:, :2] = JW.reshape(-1, 2, 6).sum(axis=0).T * sigma_common_px  # x, y shifts
        m = 2
    if sigma_scale_px > 0 and uv is not None:
        q = np.asarray(uv, float) - np.mean(uv, axis=0)
        q = q / max(math.sqrt(float(np.mean(np.sum(q * q, axis=1)))), 1e-9)
        modes[:, m] = (JW.T @ q.ravel()) * sigma_scale_px
        m += 1
    cov = Hi
    if m:
        B = Hi @ modes[:, :m]  # (6, m)
        cov = cov + B @ B.T
    return 0.5 * (cov + cov.T)


def covariance(J: np.ndarray, sigma_px: float) -> np.ndarray:
    """``sigma^2 (J^T J)^+`` (6, 6), right-perturbation twist (omega, v) of ``c_T_m``.

    ``J^T J`` positive definite (the usual case, 8 dots): its inverse; else the pseudo-inverse.
    """
    H = J.T @ J
    try:
        np.linalg.cholesky(H)
        Hi = np.linalg.inv(H)
    except np.linalg.LinAlgError:
        Hi = np.linalg.pinv(H)
    return sigma_px ** 2 * Hi


def rvec_tvec_to_T(rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    R, _ = cv2.Rodrigues(np.asarray(rvec, float).reshape(3, 1))
    return make_T(R, np.asarray(tvec, float).ravel())


def solve_sqpnp(p_m: np.ndarray, uv: np.ndarray, K: np.ndarray) -> np.ndarray | None:
    """SQPnP (globally optimal on the algebraic cost) initial pose (4, 4), or None."""
    ok, rvec, tvec = cv2.solvePnP(p_m.astype(np.float64), uv.astype(np.float64), K, None,
                                  flags=cv2.SOLVEPNP_SQPNP)
    if not ok:
        return None
    return rvec_tvec_to_T(rvec, tvec)


def solve_dlt(p_m: np.ndarray, uv: np.ndarray, K: np.ndarray) -> np.ndarray | None:
    """The thesis's DLT (2.5.3): P from the SVD null vector, ``s T = K^-1 P``, R orthonormalised.

    Poorly conditioned on the nearly planar marker; kept as the baseline of the benchmark.
    """
    n = len(p_m)
    A = np.zeros((2 * n, 12))
    X = np.hstack([p_m, np.ones((n, 1))])
    A[0::2, 0:4] = X
    A[0::2, 8:12] = -uv[:, :1] * X
    A[1::2, 4:8] = X
    A[1::2, 8:12] = -uv[:, 1:2] * X
    _, _, Vt = np.linalg.svd(A)
    P = Vt[-1].reshape(3, 4)
    M = np.linalg.solve(K, P)
    Rs = M[:, :3]
    det = np.linalg.det(Rs)
    if not np.isfinite(det) or abs(det) < 1e-300:
        return None
    s = np.cbrt(det)
    M = M / s
    U, _, Vt2 = np.linalg.svd(M[:, :3])
    R = U @ Vt2
    if np.linalg.det(R) < 0:
        return None
    T = make_T(R, M[:, 3])
    if T[2, 3] < 0:
        return None
    return T


@dataclass(frozen=True)
class Ordering:
    """Dot ordering: ``order[k]`` is the blob index of model dot ``k``; IPPE pose; cost ratio."""

    order: np.ndarray
    c_T_m: np.ndarray
    best_cost: float
    runner_up_cost: float


def order_dots(uv: np.ndarray, p_m: np.ndarray, hull_idx: np.ndarray, inner_idx: np.ndarray,
               K: np.ndarray, min_ratio: float, noise_floor_px2: float
               ) -> Ordering | str:
    """Sort 8 blobs into model order by the hull-corner + IPPE rotation test.

    ``uv`` (N, 2) ideal pixel centres in any order. Returns an :class:`Ordering` or a failure
    reason string ("ordering_ambiguous").
    """
    n_in = len(inner_idx)
    if len(uv) != len(p_m) or len(hull_idx) != 4 or n_in != 4:
        return "ordering_ambiguous"
    hull = cv2.convexHull(uv.astype(np.float32), returnPoints=False).ravel()
    if len(hull) != 4:
        return "ordering_ambiguous"
    # Front-view winding of the model hull in the image: camera on +z looking at -z.
    mh = project_ideal(_T_FRONT, p_m[hull_idx], K)
    hull_pts = uv[hull]

    def area(q: np.ndarray) -> float:
        q1 = q[_NEXT4]
        return 0.5 * float(np.sum(q[:, 0] * q1[:, 1] - q1[:, 0] * q[:, 1]))

    if np.sign(area(mh)) != np.sign(area(hull_pts)):
        hull = hull[::-1]
    in_hull = np.zeros(len(uv), bool)
    in_hull[hull] = True
    inner_blobs = np.flatnonzero(~in_hull)
    obj_c = p_m[hull_idx].astype(np.float64)
    # all IPPE solutions of the 4 hull rotations, then every projection and cost in one go
    idx_all = hull[_ROT4]  # (4, 4): row r = the hull rotated by r (blob of each model corner)
    rots, Rs, ts = [], [], []
    for rot in range(4):
        img_c = uv[idx_all[rot]].astype(np.float64)
        try:
            n_sol, rvecs, tvecs, _ = cv2.solvePnPGeneric(obj_c, img_c, K, None,
                                                         flags=cv2.SOLVEPNP_IPPE)
        except cv2.error:
            n_sol = 0
        for s in range(n_sol):
            if float(tvecs[s][2, 0]) <= 0:
                continue
            Rs.append(cv2.Rodrigues(rvecs[s])[0])
            ts.append(tvecs[s].ravel())
            rots.append(rot)
    if not rots:
        return "ordering_ambiguous"
    Ra, ta, rot_a = np.array(Rs), np.array(ts), np.array(rots)
    pts = np.concatenate([obj_c, p_m[inner_idx]])  # (8, 3): 4 corners, 4 inner
    pc = pts @ Ra.transpose(0, 2, 1) + ta[:, None, :]  # (M, 8, 3)
    xz, yz = pc[..., 0] / pc[..., 2], pc[..., 1] / pc[..., 2]
    proj = np.stack([K[0, 0] * xz + K[0, 1] * yz + K[0, 2], K[1, 1] * yz + K[1, 2]], axis=-1)
    c_cost = np.sum((proj[:, :4] - uv[idx_all[rot_a]]) ** 2, axis=(1, 2))  # (M,)
    d2 = np.sum((proj[:, 4:, None, :] - uv[inner_blobs][None, None, :, :]) ** 2, axis=3)
    costs = d2[:, np.arange(4)[None, :], PERMS4].sum(axis=2)  # (M, 24)
    j_best = np.argmin(costs, axis=1)
    tot = c_cost + costs[np.arange(len(rot_a)), j_best]
    tot = np.where(np.isfinite(tot), tot, np.inf)
    per_rot = np.full(4, np.inf)
    sol_of_rot = np.full(4, -1)
    for k in np.argsort(tot, kind="stable"):
        if sol_of_rot[rot_a[k]] < 0:
            sol_of_rot[rot_a[k]] = k
            per_rot[rot_a[k]] = tot[k]
    rank = np.argsort(per_rot, kind="stable")
    c0, c1 = float(per_rot[rank[0]]), float(per_rot[rank[1]])
    if not math.isfinite(c0):
        return "ordering_ambiguous"
    if (c1 + noise_floor_px2) < min_ratio * (c0 + noise_floor_px2):
        return "ordering_ambiguous"
    k0 = int(sol_of_rot[rank[0]])
    T0 = make_T(Ra[k0], ta[k0])
    idx0 = idx_all[rank[0]]
    inner_order = inner_blobs[PERMS4[j_best[k0]]]
    order = np.empty(len(uv), dtype=np.int64)
    order[hull_idx] = idx0
    order[inner_idx] = inner_order
    return Ordering(order, T0, c0, c1)


def pose_errors(c_T_m_true: np.ndarray, c_T_m_est: np.ndarray) -> tuple[float, float]:
    """(translation error [m], rotation error [rad]) between two marker poses."""
    from duav.geometry import inv, log_so3

    dt = float(np.linalg.norm(c_T_m_est[:3, 3] - c_T_m_true[:3, 3]))
    dr = float(np.linalg.norm(log_so3((inv(c_T_m_true) @ c_T_m_est)[:3, :3])))
    return dt, dr


def is_wrong_pose(c_T_m_true: np.ndarray, c_T_m_est: np.ndarray | None,
                  max_rot_deg: float = 5.0, max_rel_dist: float = 0.1) -> bool:
    """True if the estimate is > ``max_rot_deg`` or > ``max_rel_dist`` x distance off."""
    if c_T_m_est is None:
        return True
    dt, dr = pose_errors(c_T_m_true, c_T_m_est)
    return math.degrees(dr) > max_rot_deg or dt > max_rel_dist * float(
        np.linalg.norm(c_T_m_true[:3, 3]))


def marker_fingerprint(uv: np.ndarray, p_m: np.ndarray, hull_idx: np.ndarray,
                       inner_idx: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """How far candidate dot sets are from the marker's layout: a cheap, lenient test (no pose).

    Parameters
    ----------
    uv : (G, N, 2) ideal pixel centres of G candidate sets of N dots, any order.
    p_m : (N, 3) model dots; hull_idx (4,) the hull corners (coplanar), inner_idx the others.
    K : (3, 3) intrinsics (only for the front-view winding of the model hull).

    Returns
    -------
    err_m : (G,) for the best of the 4 hull rotations: the largest distance [m] between an
        inner dot mapped into the marker's plane (the homography of the 4 hull corners) and its
        model place, after removing the parallax of the dots' height above the corners' plane
        (a common in-plane vector x each dot's height: exact under an affine camera), for the
        best assignment of the inner dots; inf when the set's convex hull does not have
        exactly 4 corners.
    scale_px_per_m : (G,) image size of the marker (sqrt of the hull area ratio).

    Random dot sets fail by tens of millimetres; the marker's own dots pass by well under one
    dot radius (perspective beyond the affine parallax, centroid noise).
    """
    uv = np.asarray(uv, float)
    G, N = uv.shape[:2]
    err = np.full(G, np.inf)
    scale = np.zeros(G)
    if G == 0 or len(p_m) != N or len(hull_idx) != 4:
        return err, scale
    # model plane: the hull corners' (x, y); heights above their (mean) plane
    mc = p_m[hull_idx, :2]
    mi = p_m[inner_idx, :2]
    h = p_m[inner_idx, 2] - float(np.mean(p_m[hull_idx, 2]))
    mh = project_ideal(_T_FRONT, p_m[hull_idx], K)
    sgn_m = np.sign(np.sum(mh[:, 0] * mh[_NEXT4, 1] - mh[_NEXT4, 0] * mh[:, 1]))
    area_m = abs(0.5 * float(np.sum(mc[:, 0] * mc[_NEXT4, 1] - mc[_NEXT4, 0] * mc[:, 1])))
    # hull vertices of every set at once: a point is a vertex when the directions to the
    # other points leave a gap wider than pi
    dx = uv[:, None, :, :] - uv[:, :, None, :]  # (G, N, N, 2): from point i to point j
    ang = np.arctan2(dx[..., 1], dx[..., 0])
    ang[:, np.arange(N), np.arange(N)] = np.inf
    ang = np.sort(ang, axis=2)[..., :N - 1]
    gaps = np.diff(np.concatenate([ang, ang[..., :1] + 2 * math.pi], axis=2), axis=2)
    vert = gaps.max(axis=2) > math.pi
    good = vert.sum(axis=1) == 4
    hulls = np.zeros((G, 4), np.int64)
    gi = np.flatnonzero(good)
    if gi.size:
        vi = np.nonzero(vert[gi])[1].reshape(gi.size, 4)
        q = uv[gi[:, None], vi]  # (g, 4, 2): in angular order about their mean
        a = np.arctan2(q[..., 1] - q[..., 1].mean(axis=1, keepdims=True),
                       q[..., 0] - q[..., 0].mean(axis=1, keepdims=True))
        o = np.argsort(a, axis=1)
        vi = np.take_along_axis(vi, o, axis=1)
        q = np.take_along_axis(q, o[..., None], axis=1)
        ar = np.sum(q[..., 0] * q[:, _NEXT4, 1] - q[:, _NEXT4, 0] * q[..., 1], axis=1)
        flip = np.sign(ar) != sgn_m
        vi[flip] = vi[flip][:, ::-1]
        hulls[gi] = vi
        scale[gi] = np.sqrt(0.5 * np.abs(ar) / max(area_m, 1e-12))
    if gi.size == 0:
        return err, scale
    # inner blobs of each set: the N - 4 not on its hull (in index order)
    on = np.zeros((gi.size, N), bool)
    on[np.arange(gi.size)[:, None], hulls[gi]] = True
    inner = np.nonzero(~on)[1].reshape(gi.size, N - 4)
    c0 = uv[gi].mean(axis=1, keepdims=True)
    s0 = np.maximum(scale[gi], 1e-9)[:, None, None] * 0.05  # ~1 over the marker's size
    un = (uv[gi] - c0) / s0  # normalised image coordinates (conditioning)
    src = un[np.arange(gi.size)[:, None, None], hulls[gi][:, _ROT4]]  # (g, 4 rot, 4, 2)
    x, y = src[..., 0], src[..., 1]
    X, Y = mc[:, 0], mc[:, 1]
    A = np.zeros(src.shape[:2] + (8, 8))
    A[..., 0::2, 0], A[..., 0::2, 1], A[..., 0::2, 2] = x, y, 1.0
    A[..., 0::2, 6], A[..., 0::2, 7] = -X * x, -X * y
    A[..., 1::2, 3], A[..., 1::2, 4], A[..., 1::2, 5] = x, y, 1.0
    A[..., 1::2, 6], A[..., 1::2, 7] = -Y * x, -Y * y
    b = np.empty(src.shape[:2] + (8,))
    b[..., 0::2], b[..., 1::2] = X, Y
    try:
        hh = np.linalg.solve(A, b[..., None])[..., 0]  # (g, 4, 8)
    except np.linalg.LinAlgError:
        return err, scale
    ip = un[np.arange(gi.size)[:, None], inner]  # (g, n_in, 2)
    den = hh[..., None, 6] * ip[:, None, :, 0] + hh[..., None, 7] * ip[:, None, :, 1] + 1.0
    qx = (hh[..., None, 0] * ip[:, None, :, 0] + hh[..., None, 1] * ip[:, None, :, 1]
          + hh[..., None, 2]) / den
    qy = (hh[..., None, 3] * ip[:, None, :, 0] + hh[..., None, 4] * ip[:, None, :, 1]
          + hh[..., None, 5]) / den  # (g, 4, n_in): the image's inner dots in the plane
    # every assignment of the image's inner dots to the model's (parallax can move an inner
    # dot nearer another's model place: no nearest-neighbour assignment before removing it)
    perms = PERMS4 if qx.shape[2] == 4 else np.array(
        list(itertools.permutations(range(qx.shape[2]))), np.int64)
    rx = qx[..., perms] - mi[:, 0]  # (g, 4 rot, P, n_in)
    ry = qy[..., perms] - mi[:, 1]
    hs = float(h @ h)
    ex = (rx @ h) / hs if hs > 0 else np.zeros(rx.shape[:3])
    ey = (ry @ h) / hs if hs > 0 else np.zeros(rx.shape[:3])
    res = np.hypot(rx - ex[..., None] * h, ry - ey[..., None] * h).max(axis=3).min(axis=2)
    res = np.where(np.isfinite(res), res, np.inf)
    err[gi] = res.min(axis=1)
    return err, scale
