"""Marker/camera file loading, validation and the pose maths (no images)."""

from pathlib import Path

import numpy as np
import pytest
import yaml

from duav.geometry import R_from_rpy, exp_se3, inv, log_se3, make_T
from duav.vision import pose as pnp
from duav.vision.camera import CameraModel, CameraModelError
from duav.vision.marker import DEFAULT_MARKER_PATH, MarkerModelError, load_marker

REF_DOTS = np.array([  # reference/marker-layout.md table
    [0.04784, 0.02900, -0.01061], [-0.04784, 0.02900, -0.01061],
    [-0.04784, -0.02900, -0.01061], [0.04784, -0.02900, -0.01061],
    [0.01269, 0.01200, -0.00281], [0.03319, 0.00200, -0.00736],
    [-0.01367, 0.01300, -0.00303], [-0.03027, -0.00300, -0.00671]])


def test_marker_matches_reference_layout():
    m = load_marker()
    assert m.names == tuple("ABCDEFGH")
    np.testing.assert_allclose(m.dots_m, REF_DOTS, atol=6e-6)
    assert list(m.hull_idx) == [0, 1, 2, 3]
    # every dot lies on its half's plane through the fold line
    for p, n in zip(m.dots_m, m.dot_normals_m, strict=True):
        assert abs(float(p @ n)) < 1e-12


@pytest.mark.parametrize(("mutate", "field"), [
    (lambda d: d.pop("dot_diameter_m"), "dot_diameter_m"),
    (lambda d: d.__setitem__("fold_inside_angle_deg", "x"), "fold_inside_angle_deg"),
    (lambda d: d["dots"][2].__setitem__("s_m", 0.2), "dots[2].s_m"),
    (lambda d: d.__setitem__("hull_dots", ["A", "B", "C", "E"]), "hull_dots"),
    (lambda d: d["colors_bgr"].__setitem__("dot", [1, 2]), "colors_bgr.dot"),
])
def test_marker_malformed_names_file_and_field(tmp_path: Path, mutate, field):
    d = yaml.safe_load(DEFAULT_MARKER_PATH.read_text())
    mutate(d)
    p = tmp_path / "m.yaml"
    p.write_text(yaml.safe_dump(d))
    with pytest.raises(MarkerModelError) as ei:
        load_marker(p)
    assert ei.value.field == field and str(p) in str(ei.value)


def test_marker_missing_and_not_yaml(tmp_path: Path):
    with pytest.raises(MarkerModelError, match="cannot read"):
        load_marker(tmp_path / "nope.yaml")
    p = tmp_path / "bad.yaml"
    p.write_text("dots: [unclosed")
    with pytest.raises(MarkerModelError, match="YAML"):
        load_marker(p)


def test_camera_yaml_round_trip(tmp_path: Path):
    cam = CameraModel.load()
    assert (cam.width, cam.height) == (1280, 720) and 850 < cam.fx < 950
    p = tmp_path / "c.yaml"
    cam.save(p)
    d = yaml.safe_load(p.read_text())
    for key in ("image_width", "image_height", "camera_name", "camera_matrix",
                "distortion_model", "distortion_coefficients", "rectification_matrix",
                "projection_matrix"):
        assert key in d
    back = CameraModel.load(p)
    np.testing.assert_array_equal(back.K, cam.K)
    np.testing.assert_array_equal(back.dist, cam.dist)


def test_camera_project_undistort_inverse():
    cam = CameraModel.load()
    rng = np.random.default_rng(0)
    p = rng.uniform([-0.6, -0.35, 1.0], [0.6, 0.35, 1.0], (500, 3))
    uv = cam.project(p)
    np.testing.assert_allclose(cam.normalized(uv), p[:, :2], atol=1e-9)


@pytest.mark.parametrize(("edit", "field"), [
    (lambda d: d["camera_matrix"]["data"].__setitem__(0, float("nan")), "camera_matrix.data"),
    (lambda d: d["camera_matrix"]["data"].__setitem__(0, 0.0), "camera_matrix"),
    (lambda d: d["camera_matrix"]["data"].__setitem__(2, 5000.0), "camera_matrix"),
    (lambda d: d["distortion_coefficients"]["data"].__setitem__(1, float("inf")),
     "distortion_coefficients.data"),
    (lambda d: d.pop("camera_matrix"), "camera_matrix"),
    (lambda d: d.__setitem__("image_width", -3), "image_width"),
    (lambda d: d["camera_matrix"].__setitem__("rows", 2), "camera_matrix"),
])
def test_camera_bad_files(tmp_path: Path, edit, field):
    d = CameraModel.load().to_dict()
    edit(d)
    p = tmp_path / "c.yaml"
    p.write_text(yaml.safe_dump(d))
    with pytest.raises(CameraModelError) as ei:
        CameraModel.load(p)
    assert ei.value.field == field


def test_camera_direct_construction_rejects_degenerate():
    with pytest.raises(CameraModelError):
        CameraModel(1280, 720, np.diag([0.0, 900.0, 1.0]), np.zeros(5))
    with pytest.raises(CameraModelError):
        CameraModel(1280, 720, np.full((3, 3), np.nan), np.zeros(5))
    with pytest.raises(CameraModelError, match="cannot read"):
        CameraModel.load("/nonexistent/cam.yaml")


def _random_pose(rng, max_tilt_deg=60.0, d_lo=0.2, d_hi=1.5):
    d = rng.uniform(d_lo, d_hi)
    tilt = rng.uniform(0, np.radians(max_tilt_deg))
    az = rng.uniform(0, 2 * np.pi)
    R = R_from_rpy(np.pi, 0, 0) @ R_from_rpy(tilt * np.cos(az), tilt * np.sin(az),
                                             rng.uniform(-np.pi, np.pi))
    return make_T(R, [rng.uniform(-0.3, 0.3) * d, rng.uniform(-0.15, 0.15) * d, d])


def test_ordering_never_wrong_random_poses():
    """3000 seeded poses, tilt <= 60 deg, 0.3 px centre noise, shuffled: never a wrong order."""
    m, K = load_marker(), CameraModel.load().K
    rng = np.random.default_rng(42)
    rejected = 0
    for _ in range(3000):
        T = _random_pose(rng)
        uv = pnp.project_ideal(T, m.dots_m, K) + rng.normal(0, 0.3, (8, 2))
        perm = rng.permutation(8)
        o = pnp.order_dots(uv[perm], m.dots_m, m.hull_idx, m.inner_idx, K, 9.0, 1.0)
        if isinstance(o, str):
            rejected += 1
            continue
        assert np.array_equal(perm[o.order], np.arange(8))
    assert rejected < 30  # < 1 %


def test_dlt_fails_often_our_init_does_not():
    """The thesis DLT alone is wrong on many views of this nearly planar target."""
    m, K = load_marker(), CameraModel.load().K
    rng = np.random.default_rng(7)
    wrong_dlt = wrong_ours = 0
    n = 400
    for _ in range(n):
        T = _random_pose(rng)
        uv = pnp.project_ideal(T, m.dots_m, K) + rng.normal(0, 0.3, (8, 2))

        wrong_dlt += pnp.is_wrong_pose(T, pnp.solve_dlt(m.dots_m, uv, K))
        o = pnp.order_dots(uv, m.dots_m, m.hull_idx, m.inner_idx, K, 9.0, 1.0)
        if not isinstance(o, str):
            wrong_ours += pnp.is_wrong_pose(T, pnp.refine_lm(o.c_T_m, m.dots_m, uv, K).c_T_m)
    assert wrong_dlt > 0.1 * n
    assert wrong_ours == 0


def test_lm_jacobian_matches_finite_differences():
    m, K = load_marker(), CameraModel.load().K
    T = _random_pose(np.random.default_rng(3))
    uv = pnp.project_ideal(T, m.dots_m, K)
    r0, J = pnp.residual_and_jacobian(T, m.dots_m, uv, K)
    Jn = np.zeros_like(J)
    for k in range(6):
        d = np.zeros(6)
        d[k] = 1e-7
        rp, _ = pnp.residual_and_jacobian(T @ exp_se3(d), m.dots_m, uv, K)
        rm, _ = pnp.residual_and_jacobian(T @ exp_se3(-d), m.dots_m, uv, K)
        Jn[:, k] = (rp - rm) / 2e-7
    np.testing.assert_allclose(J, Jn, rtol=1e-5, atol=1e-3)



def test_closed_form_jacobian_matches_chain_rule():
    K, p_m = CameraModel.load().K, load_marker().dots_m
    rng = np.random.default_rng(21)
    for _ in range(50):
        T = exp_se3(rng.normal(0, 0.4, 6))
        T[2, 3] = abs(T[2, 3]) + 0.4
        uv = rng.normal(600, 150, (8, 2))
        r, J = pnp.residual_and_jacobian(T, p_m, uv, K)
        r2, J2 = pnp._residual_and_jacobian_reference(T, p_m, uv, K)
        np.testing.assert_allclose(r, r2, rtol=0, atol=1e-9)
        np.testing.assert_allclose(J, J2, rtol=0, atol=1e-9 * np.abs(J2).max())


def _refine_lm_before(T0, p_m, uv, K, max_iter=30, tol=1e-9, step_tol=1e-8, weights=None):
    """The LM before its augmented-Jacobian product and predicted-decrease stop: separate
    normal matrix / gradient / cost, every step taken until the decrease falls below tol."""
    import cv2

    T = np.array(T0, float)
    w2 = None if weights is None else np.repeat(np.asarray(weights, float), 2)

    def rj(T_):
        r_, J_ = pnp.residual_and_jacobian(T_, p_m, uv, K)
        if w2 is not None:
            r_, J_ = r_ * w2, J_ * w2[:, None]
        return r_, J_

    r, J = rj(T)
    cost, lam = float(r @ r), 1e-3
    for _ in range(max_iter):
        H, g = J.T @ J, J.T @ r
        A = H.copy()
        A.flat[::7] += lam * (H.flat[::7] + 1e-12)
        ok, dx = cv2.solve(A, -g[:, None], flags=cv2.DECOMP_LU)
        if not ok or not np.all(np.isfinite(dx)):
            break
        dx = dx.ravel()
        if float(dx @ dx) < step_tol ** 2:
            break
        T_new = pnp._retract(T, dx)
        if T_new[2, 3] <= 0:
            lam *= 10.0
            continue
        r_new, J_new = rj(T_new)
        cost_new = float(r_new @ r_new)
        if cost_new <= cost:
            done = cost - cost_new <= tol * max(cost, 1e-12)
            T, r, J, cost, lam = T_new, r_new, J_new, cost_new, max(lam / 10.0, 1e-9)
            if done:
                break
        else:
            lam *= 10.0
            if lam > 1e6:
                break
    return T, cost


def test_lm_reaches_the_minimum_the_stepwise_lm_did():
    """The LM (one product of [J | r] per step, stopping before a step predicted to gain
    less than tol) ends where the step-by-step LM ended: the same pose to 1e-4 of the norm of
    the residuals seen there, a cost no more than 1e-8 relative above; unweighted and
    weighted, near and far starts; its residual and Jacobian are those at the pose it
    returns."""
    m, K = load_marker(), CameraModel.load().K
    rng = np.random.default_rng(17)
    for trial in range(60):
        T = _random_pose(rng)
        uv = pnp.project_ideal(T, m.dots_m, K) + rng.normal(0, 0.3, (8, 2))
        T0 = T @ exp_se3(rng.normal(0, 0.02 if trial % 2 else 0.1, 6))
        w = rng.uniform(2.0, 20.0, 8) if trial % 3 else None
        fit = pnp.refine_lm(T0, m.dots_m, uv, K, 30, weights=w)
        T_ref, cost_ref = _refine_lm_before(T0, m.dots_m, uv, K, weights=w)
        r, J = pnp.residual_and_jacobian(fit.c_T_m, m.dots_m, uv, K)
        np.testing.assert_allclose(fit.residual, r, rtol=0, atol=1e-9)
        np.testing.assert_allclose(fit.J, J, rtol=1e-12, atol=1e-9)
        ww = np.ones(16) if w is None else np.repeat(w, 2)
        assert float(np.sum((r * ww) ** 2)) <= cost_ref * (1 + 1e-8) + 1e-12
        # the two ends differ by a step that moves the weighted residuals by a 1e-4th of
        # their norm at most (weakly seen directions -- rotation far away -- may move more in
        # radians, never in what the image shows)
        xi = log_se3(inv(T_ref) @ fit.c_T_m)
        Jw = J * ww[:, None]
        assert float(xi @ (Jw.T @ Jw) @ xi) <= 1e-8 * cost_ref + 1e-14
        dt, dr = pnp.pose_errors(T_ref, fit.c_T_m)
        assert dt < 1e-5 * float(np.linalg.norm(T_ref[:3, 3])) and dr < 1e-4
        assert fit.converged


def test_image_noise_covariance_is_the_sandwich():
    """``covariance_image_noise`` (H^-1 plus the mapped shift/scale modes) against the
    sandwich A S A^T it stands for, S = diag(sigma^2) + sigma_c^2 U U^T + sigma_s^2 q q^T."""
    rng = np.random.default_rng(19)
    for _ in range(40):
        n = int(rng.integers(4, 12))
        J = rng.normal(0, 100, (2 * n, 6))
        sig = rng.uniform(0.05, 0.5, n)
        uv = rng.uniform(0, 1000, (n, 2))
        s2 = np.repeat(sig ** 2, 2)
        A = np.linalg.inv((J / s2[:, None]).T @ J) @ (J / s2[:, None]).T
        U = np.tile(np.eye(2), (n, 1))
        q = uv - uv.mean(axis=0)
        q = (q / np.sqrt(np.mean(np.sum(q * q, axis=1)))).reshape(-1, 1)
        for sc, ss in ((0.0, 0.0), (0.03, 0.0), (0.0, 0.02), (0.03, 0.02)):
            S = np.diag(s2) + sc ** 2 * U @ U.T + ss ** 2 * q @ q.T
            want = A @ S @ A.T
            got = pnp.covariance_image_noise(J, sig, sc, uv, ss)
            np.testing.assert_allclose(got, want, rtol=1e-8, atol=1e-12 * np.abs(want).max())
            np.testing.assert_array_equal(got, got.T)
