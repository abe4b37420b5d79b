"""Marker/camera file loading, validation and the pose maths (no images)."""

from pathlib import Path

import numpy as np
import pytest
import yaml

from duav.geometry import R_from_rpy, exp_se3, make_T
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
