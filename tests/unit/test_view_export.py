"""``python -m duav.report RUN.mcap --foxglove``: a synthetic recording with known content
converted, then read back with the mcap package and decoded with the schemas the file
declares (protobuf descriptors from its schema records, JSON schemas)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from duav.geometry import make_T
from duav.runtime.recording import McapRecorder, RecordingError
from duav.view.convert import TOPICS
from duav.view.export import export_foxglove
from duav.view.wsclient import protobuf_decoder
from schemas import (
    ArmState,
    Estimate,
    Event,
    Image,
    ImuSample,
    MarkerDetection,
    SimDrone,
    StrategyState,
    encode,
)
from tests.conftest import REPO

T0 = 1_800_000_000_000_000_000
MS = 1_000_000
OFFSET = np.array([0.003, 0.0, -0.004])  # estimate - truth: 5 mm


def _recording(path: Path) -> Path:
    msgs: list[tuple[int, str, object]] = []
    for i in range(300):  # 3 s at 100 Hz
        ns = T0 + i * 10 * MS
        g_T_m = make_T(p=np.array([0.8, 0.1 - 0.001 * i, 0.4]))
        msgs.append((ns, "duav/sim/drone", SimDrone(
            stamp_ns=ns, g_T_m=g_T_m, g_T_i=g_T_m, v_g=np.zeros(3), a_g=np.zeros(3),
            omega_i=np.zeros(3))))
        est = g_T_m.copy()
        est[:3, 3] += OFFSET
        msgs.append((ns + MS, "duav/fusion/estimate", Estimate(
            stamp_ns=ns, estimator="gtsam", g_T_m=est, v_g=np.zeros(3), cov=np.eye(6) * 1e-6,
            reliable=True, vision_age_s=0.05)))
        msgs.append((ns + 2 * MS, "duav/arm/state", ArmState(
            stamp_ns=ns, g_T_h=make_T(p=np.array([0.3, 0.0, 0.5])), g_T_h_cmd=np.eye(4),
            joints=np.zeros(7), fri_state=2, quality=3, remote_state="CMD",
            reply_latency_us={"p50": 45.0, "p99": 80.0}, counters={"krc_miss_counter": 0})))
        msgs.append((ns + 3 * MS, "duav/imu", ImuSample(
            stamp_ns=ns, accel_i=np.zeros(3), gyro_i=np.zeros(3), q_w_i=np.array([1.0, 0, 0, 0]))))
    for k in range(3):  # one frame a second, as the recorder keeps them, and its detection
        ns = T0 + k * 1000 * MS
        frame = np.full((720, 1280, 3), 60 + 40 * k, np.uint8)
        msgs.append((ns + 30 * MS, "duav/camera/image", Image(stamp_ns=ns, data=frame)))
        msgs.append((ns + 60 * MS, "duav/vision/marker", MarkerDetection(
            stamp_ns=ns, ok=True, image_points=np.array([[640.0, 360.0]] * 8))))
    for k, s in enumerate(["spot", "watch", "watch", "stalk"]):
        ns = T0 + k * 700 * MS
        msgs.append((ns, "duav/strategy/state", StrategyState(stamp_ns=ns, strategy=s,
                                                              reason=f"because {k}")))
    msgs.append((T0 + 2500 * MS, "duav/events/strategy", Event(
        stamp_ns=T0 + 2500 * MS, node="strategy", level="warning", text="late setpoint")))
    msgs.sort(key=lambda x: x[0])
    rec = McapRecorder(path)
    for ns, key, m in msgs:
        rec.write(key, encode(m), ns, ns)  # type: ignore[arg-type]
    rec.write("duav/junk", b"not a message", msgs[-1][0], msgs[-1][0])
    rec.close()
    return path


def _read_back(path: Path) -> dict[str, list[tuple[int, object]]]:
    """Every message, decoded with the schema its channel declares: topic -> [(log_time, msg)]."""
    out: dict[str, list[tuple[int, object]]] = {}
    decoders: dict[int, object] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            dec = decoders.get(channel.id)
            if dec is None:
                assert schema is not None, channel.topic
                if channel.message_encoding == "protobuf":
                    assert schema.encoding == "protobuf"
                    dec = protobuf_decoder(schema.name, schema.data)
                else:
                    assert (channel.message_encoding, schema.encoding) == ("json", "jsonschema")
                    js = json.loads(schema.data)
                    dec = lambda b, js=js: (jsonschema.validate(json.loads(b), js),  # noqa: E731
                                            json.loads(b))[1]
                decoders[channel.id] = dec
            out.setdefault(channel.topic, []).append((message.log_time, dec(message.data)))
    return out


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    src = _recording(tmp_path_factory.mktemp("fx") / "run.mcap")
    st = export_foxglove(src)
    assert st.path == src.with_name("run.foxglove.mcap")
    assert st.undecodable == 1 and not st.truncated
    return src, st.path


def test_every_channel_decodes_with_its_declared_schema(exported: tuple[Path, Path]) -> None:
    _, dst = exported
    got = _read_back(dst)
    assert set(got) == set(TOPICS)
    with open(dst, "rb") as f:
        channels = make_reader(f).get_summary().channels.values()
    for ch in channels:
        kind = TOPICS[ch.topic]
        assert ch.message_encoding == ("json" if isinstance(kind, dict) else "protobuf")


def test_the_exported_values_are_the_recorded_ones(exported: tuple[Path, Path]) -> None:
    _, dst = exported
    got = _read_back(dst)
    tf = {}
    for log_ns, m in got["/tf"]:
        for t in m.transforms:  # type: ignore[attr-defined]
            tf.setdefault(t.child_frame_id, []).append((log_ns, t))
    assert len(tf["m"]) == 300 and len(tf["m_true"]) == 300 and len(tf["h"]) == 300
    log_ns, t = tf["m"][10]
    assert log_ns == T0 + 10 * 10 * MS + MS  # written at the recording's log time
    assert [t.translation.x, t.translation.y, t.translation.z] == pytest.approx(
        [0.8 + OFFSET[0], 0.1 - 0.01 + OFFSET[1], 0.4 + OFFSET[2]])
    errs = [m["error_norm_m"] for _, m in got["/plot/estimate"]]  # type: ignore[index]
    assert len(errs) == 300 and np.allclose(errs, 0.005)
    assert [m.message for _, m in got["/log"]] == [  # type: ignore[attr-defined]
        "- -> spot: because 0", "spot -> watch: because 1", "watch -> stalk: because 3",
        "late setpoint"]
    images = [m for _, m in got["/camera/image"]]
    assert len(images) == 3 and len(got["/camera/annotations"]) == 3
    frame = cv2.imdecode(np.frombuffer(images[2].data, np.uint8), cv2.IMREAD_COLOR)  # type: ignore
    assert frame.shape == (360, 640, 3) and abs(int(frame[100, 100, 0]) - 140) <= 3
    assert got["/plot/fri"][0][1]["reply_latency_us"] == {"p50": 45.0, "p99": 80.0}  # type: ignore


def test_cli_and_a_file_that_is_not_mcap(exported: tuple[Path, Path], tmp_path: Path) -> None:
    src, _ = exported
    out = tmp_path / "view.mcap"
    r = subprocess.run([sys.executable, "-m", "duav.report", str(src), "--foxglove", "--out",
                        str(out)], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == str(out) and out.stat().st_size > 10_000
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"hello, not an mcap")
    with pytest.raises(RecordingError, match="not an MCAP file"):
        export_foxglove(bad, tmp_path / "x.mcap")
    assert not (tmp_path / "x.mcap").exists()
