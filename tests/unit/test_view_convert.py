"""duav -> Foxglove conversion, in process: geometry against known truth, decimation, pairing,
and every message decoded back through the protobuf schema it declares."""

from __future__ import annotations

import cv2
import jsonschema
import numpy as np
import pytest

from duav.geometry import R_from_quat, exp_so3, make_T
from duav.view.convert import (
    ANNOTATIONS,
    IMAGE,
    LOG,
    PLOT_ESTIMATE,
    PLOT_FRI,
    SCENE,
    TF,
    TOPICS,
    FoxgloveConverter,
    ViewConfig,
    ellipsoid_2sigma,
    frustum_points,
)
from duav.view.wsclient import protobuf_decoder
from schemas import ArmState, Estimate, Event, Image, MarkerDetection, SimDrone, StrategyState

T0 = 1_800_000_000_000_000_000


def _roundtrip(msg: object) -> object:
    schema = msg.get_schema()  # type: ignore[attr-defined]
    assert schema.encoding == "protobuf"
    return protobuf_decoder(schema.name, schema.data)(msg.encode())  # type: ignore[attr-defined]


def _pose(rng: np.random.Generator) -> np.ndarray:
    return make_T(exp_so3(rng.normal(size=3)), rng.normal(size=3))


def _estimate(T: np.ndarray, stamp: int, cov: np.ndarray | None = None,
              reliable: bool = True) -> Estimate:
    return Estimate(stamp_ns=stamp, estimator="gtsam", g_T_m=T, v_g=np.zeros(3),
                    cov=np.eye(6) * 1e-6 if cov is None else cov, reliable=reliable,
                    vision_age_s=0.02)


def _truth(T: np.ndarray, stamp: int) -> SimDrone:
    return SimDrone(stamp_ns=stamp, g_T_m=T, g_T_i=T, v_g=np.zeros(3), a_g=np.zeros(3),
                    omega_i=np.zeros(3))


def _by_topic(out: list[tuple[str, object]], topic: str) -> list[object]:
    return [m for t, m in out if t == topic]


def test_transforms_carry_the_pose_exactly() -> None:
    rng = np.random.default_rng(3)
    conv = FoxgloveConverter()
    for _ in range(20):
        T = _pose(rng)
        out = conv.convert(_estimate(T, T0 + 123))
        (tf,) = _by_topic(out, TF)
        (t,) = _roundtrip(tf).transforms  # type: ignore[attr-defined]
        assert (t.parent_frame_id, t.child_frame_id) == ("g", "m")
        assert t.timestamp.seconds * 10**9 + t.timestamp.nanos == T0 + 123
        q = [t.rotation.w, t.rotation.x, t.rotation.y, t.rotation.z]
        assert np.allclose(R_from_quat(q), T[:3, :3], atol=1e-12)
        assert np.allclose([t.translation.x, t.translation.y, t.translation.z], T[:3, 3])


def test_arm_state_gives_g_h_and_the_camera_mount_and_never_a_zero_pose() -> None:
    conv = FoxgloveConverter()
    T = make_T(p=np.array([0.4, 0.0, 0.5]))
    arm = dict(g_T_h_cmd=T, joints=np.zeros(7), fri_state=2, quality=3, remote_state="CMD",
               reply_latency_us={"p50": 40.0, "p99": 90.0, "max": float("nan")},
               counters={"krc_miss_counter": 2})
    out = conv.convert(ArmState(stamp_ns=T0, g_T_h=T, **arm))
    frames = [(t.parent_frame_id, t.child_frame_id)
              for t in _roundtrip(_by_topic(out, TF)[0]).transforms]  # type: ignore[attr-defined]
    assert frames == [("g", "h"), ("h", "c")]
    (fri,) = _by_topic(out, PLOT_FRI)
    jsonschema.validate(fri, TOPICS[PLOT_FRI])
    assert fri["reply_latency_us"] == {"p50": 40.0, "p99": 90.0}  # NaN is not JSON
    assert fri["counters"] == {"krc_miss_counter": 2}
    # Before the first MSR datagram the measured pose is all zeros: no frame from it.
    out = conv.convert(ArmState(stamp_ns=T0, g_T_h=np.zeros((4, 4)), **arm))
    assert not _by_topic(out, TF) and _by_topic(out, PLOT_FRI)


def test_the_ellipsoid_surface_is_at_two_sigma() -> None:
    rng = np.random.default_rng(7)
    for _ in range(50):
        A = rng.normal(size=(6, 6)) * 0.01
        cov = A @ A.T + np.eye(6) * 1e-8
        T = _pose(rng)
        g_T_e, size = ellipsoid_2sigma(T, cov)
        assert np.linalg.det(g_T_e[:3, :3]) == pytest.approx(1.0)
        assert np.allclose(g_T_e[:3, 3], T[:3, 3])
        P_inv = np.linalg.inv(cov[3:6, 3:6])
        for _ in range(5):
            u = rng.normal(size=3)
            u /= np.linalg.norm(u)
            e = g_T_e[:3, :3] @ (size / 2 * u)  # a point of the drawn surface
            assert e @ P_inv @ e == pytest.approx(4.0, rel=1e-6)  # Mahalanobis distance 2


def test_the_frustum_reaches_the_image_corners() -> None:
    conv = FoxgloveConverter()
    cam = conv.camera
    pts = frustum_points(cam, 0.6)
    assert pts.shape == (16, 3)
    far = pts[1:8:2]
    assert np.allclose(far[:, 2], 0.6) and np.allclose(pts[0:8:2], 0.0)
    uv = cam.project(far)  # with the lens distortion: back at the image corners
    W, H = cam.size
    assert np.allclose(uv, [[0, 0], [W, 0], [W, H], [0, H]], atol=1e-3)


def test_estimate_vs_truth_is_paired_by_stamp() -> None:
    conv = FoxgloveConverter()
    truth = make_T(p=np.array([0.7, 0.1, 0.45]))
    conv.convert(_truth(truth, T0))
    est = truth.copy()
    est[:3, 3] += [0.003, -0.004, 0.0]
    cov = np.diag([1e-4] * 3 + [1e-6, 4e-6, 9e-6])
    (plot,) = _by_topic(conv.convert(_estimate(est, T0 + 10_000_000, cov)), PLOT_ESTIMATE)
    jsonschema.validate(plot, TOPICS[PLOT_ESTIMATE])
    assert plot["error_norm_m"] == pytest.approx(0.005)
    assert plot["error_m"]["y"] == pytest.approx(-0.004)
    assert plot["sigma2_m"] == pytest.approx({"x": 0.002, "y": 0.004, "z": 0.006})
    assert plot["error_angle_rad"] == pytest.approx(0.0, abs=1e-7)
    est[:3, :3] = exp_so3(np.array([0.0, 0.06, 0.08]))  # 0.1 rad off
    (plot,) = _by_topic(conv.convert(_estimate(est, T0 + 20_000_000, cov)), PLOT_ESTIMATE)
    assert plot["error_angle_rad"] == pytest.approx(0.1)
    # No truth close in time (or none at all, on hardware): no error fields, still valid.
    (plot,) = _by_topic(conv.convert(_estimate(est, T0 + 200_000_000)), PLOT_ESTIMATE)
    jsonschema.validate(plot, TOPICS[PLOT_ESTIMATE])
    assert "error_m" not in plot and "truth_m" not in plot


def test_sampled_estimates_all_get_their_truth() -> None:
    """The live view samples the newest estimate and truth at rate_hz (15 Hz: 67 ms apart,
    beyond the 25 ms pairing window): in each batch the truth is converted first, whatever
    the order of the batch, so every estimate is plotted with its error."""
    conv = FoxgloveConverter()
    truth = make_T(p=np.array([0.7, 0.1, 0.45]))
    est = truth.copy()
    est[:3, 3] += [0.002, 0.0, 0.0]
    period = 66_666_667
    for k in range(10):
        t = T0 + k * period
        batch = [_estimate(est, t - 3_000_000), _truth(truth, t)]  # the estimate lags 3 ms
        (plot,) = _by_topic(conv.convert_latest(batch), PLOT_ESTIMATE)
        assert plot["error_norm_m"] == pytest.approx(0.002), k


def test_scene_entities_of_estimate_truth_and_static_parts() -> None:
    conv = FoxgloveConverter()
    T = make_T(p=np.array([0.7, 0.1, 0.45]))
    ids = [e.id for m in _by_topic(conv.convert(_estimate(T, T0)) + conv.convert(_truth(T, T0)),
                                   SCENE) for e in _roundtrip(m).entities]  # type: ignore
    assert ids == ["estimate", "drone_true"]
    static = conv.static(T0)
    (scene,) = _by_topic(static, SCENE)
    ents = {e.id: e for e in _roundtrip(scene).entities}  # type: ignore[attr-defined]
    assert set(ents) == {"camera_frustum", "reachable_space"}
    assert ents["camera_frustum"].frame_id == "c" and len(ents["camera_frustum"].lines[0].points) \
        == 16
    # default reachable space: one 0.78 m sphere minus a 0.25 m one around the shoulder
    sizes = sorted(s.size.x for s in ents["reachable_space"].spheres)
    assert sizes == pytest.approx([0.5, 1.56])
    assert conv.static(T0 + 1_000_000_000) == []  # resent only every static_period_s
    assert conv.static(T0 + 2_000_000_000)


def _frame(stamp: int, value: int = 90) -> Image:
    data = np.full((720, 1280, 3), value, np.uint8)
    cv2.circle(data, (640, 360), 50, (0, 255, 255), -1)
    return Image(stamp_ns=stamp, data=data)


def _detection(stamp: int) -> MarkerDetection:
    return MarkerDetection(stamp_ns=stamp, ok=True, image_points=np.array(
        [[600.0, 340.0], [680.0, 380.0]]), roi=(500, 300, 280, 120), reproj_rms_px=0.4)


def test_images_are_decimated_scaled_and_annotated_on_the_frames_shown() -> None:
    conv = FoxgloveConverter(ViewConfig(image_hz=2.0, image_scale=0.5))
    period = 1_000_000_000 // 30
    shown, annotated = [], []
    for k in range(60):  # 2 s at 30 fps
        stamp = T0 + k * period
        if k % 2:  # half the detections arrive before their frame is converted
            annotated += _by_topic(conv.convert(_detection(stamp)), ANNOTATIONS)
            out = conv.convert(_frame(stamp))
        else:
            out = conv.convert(_frame(stamp))
            out += conv.convert(_detection(stamp))
        annotated += _by_topic(out, ANNOTATIONS)
        shown += _by_topic(out, IMAGE)
    assert len(shown) == 4  # 2 Hz over 2 s
    assert len(annotated) == 4  # one per frame shown, none for the frames not shown
    for img, ann in zip(shown, annotated, strict=True):
        img, ann = _roundtrip(img), _roundtrip(ann)
        assert (img.timestamp.seconds, img.timestamp.nanos) == (ann.timestamp.seconds,
                                                                 ann.timestamp.nanos)
        frame = cv2.imdecode(np.frombuffer(img.data, np.uint8), cv2.IMREAD_COLOR)
        assert frame.shape == (360, 640, 3)
        assert np.abs(frame[180, 320].astype(int) - [0, 255, 255]).max() < 30  # the disc
        pts = [(p.x, p.y) for p in ann.points[0].points]
        assert pts == [(300.0, 170.0), (340.0, 190.0)]  # scaled with the frame
    assert FoxgloveConverter(ViewConfig(image_hz=0)).convert(_frame(T0)) == []


def test_strategy_transitions_and_events_become_logs() -> None:
    conv = FoxgloveConverter()
    logs = []
    for k, s in enumerate(["spot", "spot", "watch", "watch", "stalk"]):
        logs += _by_topic(conv.convert(StrategyState(stamp_ns=T0 + k, strategy=s,
                                                     reason=f"r{k}")), LOG)
    assert [m.encode() and _roundtrip(m).message for m in logs] == [  # type: ignore
        "- -> spot: r0", "spot -> watch: r2", "watch -> stalk: r4"]
    (ev,) = _by_topic(conv.convert(Event(stamp_ns=T0, node="fri_bridge", level="warning",
                                         text="heartbeat lost")), LOG)
    ev = _roundtrip(ev)
    assert (ev.name, ev.message, ev.level) == ("fri_bridge", "heartbeat lost", 3)  # WARNING


def test_the_saved_layout_shows_only_channels_and_fields_the_view_has() -> None:
    import json
    import re
    from pathlib import Path

    layout = json.loads((Path(__file__).resolve().parents[2] / "docs" /
                         "foxglove-layout.json").read_text())
    panels = layout["configById"]
    leaves = re.findall(r'"([A-Za-z0-9]+![a-z_]+)"', json.dumps(layout["layout"]))
    assert sorted(leaves) == sorted(panels)  # every panel placed, none dangling
    assert {p.split("!")[0] for p in panels} >= {"3D", "Image", "Plot", "RosOut"}
    for pid, cfg in panels.items():
        for topic in re.findall(r'"(/[a-z_/]+)', json.dumps(cfg)):
            base = next((t for t in TOPICS if topic == t or topic.startswith(t + ".")), None)
            assert base is not None or topic in ("/move_base_simple/goal", "/clicked_point",
                                                 "/initialpose"), (pid, topic)
        for s in cfg.get("paths", []):  # plot fields exist in the channel's JSON schema
            topic, *fields = s["value"].split(".")
            node = TOPICS[topic]
            for f in fields:
                node = node["properties"][f] if "properties" in node else \
                    node["additionalProperties"]
            assert node["type"] == "number", s["value"]


def test_compressed_frames_pass_through_untouched() -> None:
    from duav.view.convert import CALIBRATION, compressed_size

    conv = FoxgloveConverter(ViewConfig(image_hz=30.0, image_scale=0.5))
    raw = _frame(T0)
    for enc in ("jpeg", "png"):
        img = raw.compress(enc)
        out = conv.convert(img)
        (sent,) = _by_topic(out, IMAGE)
        assert sent.encode() and _roundtrip(sent).data == img.data.tobytes()  # type: ignore
        assert _roundtrip(sent).format == enc  # type: ignore[attr-defined]
        assert compressed_size(img.data.tobytes(), enc) == (1280, 720)
        (cal,) = _by_topic(out, CALIBRATION)
        assert (_roundtrip(cal).width, _roundtrip(cal).height) == (1280, 720)  # type: ignore
        (ann,) = _by_topic(conv.convert(_detection(img.stamp_ns)), ANNOTATIONS)
        pts = [(p.x, p.y) for p in _roundtrip(ann).points[0].points]  # type: ignore
        assert pts == [(600.0, 340.0), (680.0, 380.0)]  # full size: not scaled
        raw = _frame(raw.stamp_ns + 50_000_000)
    assert compressed_size(b"\xff\xd8garbage", "jpeg") is None


def test_an_estimate_lagging_the_newest_truth_is_paired_with_its_own() -> None:
    """On a loaded machine the newest estimate lags the newest truth by more than the 25 ms
    pairing window; the truths noted between two ticks (100 Hz) pair it with its own stamp,
    and the error is the one at that instant (the drone moves 1 mm per 10 ms here)."""
    conv = FoxgloveConverter()
    period, lag = 66_666_667, 120_000_000

    def truth_at(t: int) -> np.ndarray:
        return make_T(p=np.array([0.7 + 0.1 * (t - T0) / 1e9, 0.1, 0.45]))

    t_note = T0
    for k in range(2, 10):  # from the first tick whose estimate is newer than T0
        t = T0 + k * period
        while t_note < t:  # the truths the view's ring held since the last tick
            conv.note_truth(_truth(truth_at(t_note), t_note))
            t_note += 10_000_000
        t_est = (t - lag) // 10_000_000 * 10_000_000
        est = truth_at(t_est)
        est[:3, 3] += [0.0, 0.003, 0.0]
        batch = [_estimate(est, t_est), _truth(truth_at(t), t)]
        (plot,) = _by_topic(conv.convert_latest(batch), PLOT_ESTIMATE)
        assert plot["error_norm_m"] == pytest.approx(0.003, abs=1e-9), k
    # Without the noted truths the lagging estimate has no truth within 25 ms.
    bare = FoxgloveConverter()
    (plot,) = _by_topic(bare.convert_latest(
        [_estimate(truth_at(T0), T0), _truth(truth_at(T0 + lag), T0 + lag)]), PLOT_ESTIMATE)
    assert "error_m" not in plot
