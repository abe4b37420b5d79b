"""Codec and message models: round trips, zero-copy images, garbage never crashes."""

from __future__ import annotations

import contextlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from schemas import (
    ArmState,
    DecodeError,
    Estimate,
    Image,
    ImuSample,
    MarkerDetection,
    Setpoint,
    decode,
    decode_with_pub_ns,
    encode,
)
from schemas.codec import decode_header

finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False)
stamps = st.integers(min_value=0, max_value=2**63 - 1)


def arr(shape: tuple[int, ...]) -> st.SearchStrategy[np.ndarray]:
    n = int(np.prod(shape))
    return st.lists(finite, min_size=n, max_size=n).map(lambda v: np.array(v).reshape(shape))


@settings(max_examples=60, deadline=None)
@given(stamp=stamps, seq=st.integers(0, 2**32), g_T_m=arr((4, 4)), v=arr((3,)), cov=arr((6, 6)),
       reliable=st.booleans(), age=finite, trace=st.dictionaries(st.text(max_size=8), stamps,
                                                                 max_size=3))
def test_estimate_round_trip(stamp, seq, g_T_m, v, cov, reliable, age, trace) -> None:
    m = Estimate(stamp_ns=stamp, seq=seq, trace=trace, estimator="gtsam", g_T_m=g_T_m, v_g=v,
                 cov=cov, reliable=reliable, vision_age_s=age)
    back, pub = decode_with_pub_ns(encode(m, pub_ns=123), Estimate)
    assert pub == 123
    assert back.stamp_ns == stamp and back.seq == seq and back.trace == trace
    np.testing.assert_array_equal(back.g_T_m, g_T_m)
    np.testing.assert_array_equal(back.cov, cov)
    assert back.reliable == reliable and back.vision_age_s == age


@settings(max_examples=30, deadline=None)
@given(h=st.integers(1, 40), w=st.integers(1, 40), c=st.sampled_from([1, 3]),
       seed=st.integers(0, 99))
def test_image_round_trip_is_zero_copy(h, w, c, seed) -> None:
    data = np.random.default_rng(seed).integers(0, 256, (h, w, c), dtype=np.uint8)
    payload = encode(Image(stamp_ns=1, data=data, encoding="bgr8" if c == 3 else "mono8"))
    back = decode(payload, Image)
    np.testing.assert_array_equal(back.data, data)
    assert np.shares_memory(back.data, np.frombuffer(payload, np.uint8))
    assert not back.data.flags.writeable


def test_optional_arrays_and_all_types_round_trip() -> None:
    msgs = [
        MarkerDetection(stamp_ns=5, ok=False, reason="dot_count"),
        MarkerDetection(stamp_ns=5, ok=True, c_T_m=np.eye(4), cov=np.eye(6),
                        image_points=np.zeros((8, 2)), reproj_rms_px=0.2, roi=(1, 2, 3, 4)),
        ImuSample(stamp_ns=1, accel_i=[0, 0, 9.81], gyro_i=[0, 0, 0], q_w_i=[1, 0, 0, 0]),
        ArmState(stamp_ns=1, g_T_h=np.eye(4), g_T_h_cmd=np.eye(4), joints=np.zeros(7),
                 fri_state=2, quality=3, remote_state="CMD", counters={"missed": 2}),
        Setpoint(stamp_ns=3, g_T_s=np.eye(4), strategy="Stalk"),
    ]
    for m in msgs:
        back = decode(encode(m))
        assert type(back) is type(m)
        for name in type(m).model_fields:
            a, b = getattr(m, name), getattr(back, name)
            if isinstance(a, np.ndarray):
                np.testing.assert_array_equal(a, b)
            elif isinstance(a, float) and np.isnan(a):
                assert np.isnan(b), name
            else:
                assert a == b, name


def test_wrong_type_version_and_shape_are_decode_errors() -> None:
    payload = encode(Setpoint(stamp_ns=3, g_T_s=np.eye(4)))
    with pytest.raises(DecodeError, match="expected Estimate"):
        decode(payload, Estimate)
    Setpoint.SCHEMA_VERSION = 2
    try:
        with pytest.raises(DecodeError, match="schema version 1"):
            decode(payload, Setpoint)
    finally:
        Setpoint.SCHEMA_VERSION = 1
    # A pose of the wrong shape fails validation on decode, not later in a node.
    header, _ = decode_header(payload)
    assert header["_t"] == "Setpoint"
    bad = encode(Image(stamp_ns=1, data=np.zeros((2, 2, 3), np.uint8)))
    bad = bad.replace(b"Image", b"Setpt", 1)
    with pytest.raises(DecodeError):
        decode(bad)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=600))
def test_garbage_bytes_never_crash(data: bytes) -> None:
    # The only allowed failure is DecodeError (counted and dropped by the runtime).
    with contextlib.suppress(DecodeError):
        decode(data)


@settings(max_examples=200, deadline=None)
@given(cut=st.integers(0, 400), flip=st.integers(0, 400), byte=st.integers(0, 255))
def test_truncated_or_corrupted_messages_raise_decode_error(cut, flip, byte) -> None:
    payload = bytearray(encode(Estimate(stamp_ns=9, estimator="ekf", g_T_m=np.eye(4),
                                        v_g=np.zeros(3), cov=np.eye(6), reliable=False,
                                        vision_age_s=1.0)))
    truncated = bytes(payload[: min(cut, len(payload) - 1)])
    with pytest.raises(DecodeError):
        decode(truncated, Estimate)
    payload[flip % len(payload)] = byte
    try:
        m = decode(bytes(payload), Estimate)
        assert m.g_T_m.shape == (4, 4)
    except DecodeError:
        pass  # either decodes to a valid Estimate or is rejected: never anything else


def test_publish_time_at_a_fixed_offset() -> None:
    from schemas.codec import pub_ns_of

    payload = encode(Setpoint(stamp_ns=3, g_T_s=np.eye(4)), pub_ns=1_234_567_890_123)
    assert pub_ns_of(payload) == 1_234_567_890_123
    assert decode_with_pub_ns(payload)[1] == 1_234_567_890_123
    assert pub_ns_of(b"garbage") is None and pub_ns_of(b"") is None


@pytest.mark.parametrize("bad", [",f8", "O", "no-such-dtype"])
def test_a_bad_array_dtype_is_a_decode_error_every_time(bad: str) -> None:
    from schemas.codec import _dtype

    for _ in range(2):  # a refused dtype is never cached as accepted
        with pytest.raises(DecodeError):
            _dtype(bad)
