"""Byte-exact tests of the FRI 1.0 codec against the documented table
(/work/shared/reference/fri-1.0-protocol.md)."""

from __future__ import annotations

import struct

import pytest

from duav.fri import codec as C  # noqa: N812

# (offset, struct char, count, field) exactly as the reference table lists them.
MSR_TABLE = [
    (0, "H", 1, "sendSeqCount"), (2, "H", 1, "reflSeqCount"), (4, "H", 1, "packetSize"),
    (6, "H", 1, "datagramId"), (8, "f", 16, "krl.realData"), (72, "i", 16, "krl.intData"),
    (136, "H", 1, "krl.boolData"), (138, "H", 1, "krl.fill"), (140, "f", 1, "intf.timestamp"),
    (144, "H", 1, "intf.state"), (146, "H", 1, "intf.quality"),
    (148, "f", 1, "intf.desiredMsrSampleTime"), (152, "f", 1, "intf.desiredCmdSampleTime"),
    (156, "f", 1, "intf.safetyLimits"), (160, "f", 1, "intf.stat.answerRate"),
    (164, "f", 1, "intf.stat.latency"), (168, "f", 1, "intf.stat.jitter"),
    (172, "f", 1, "intf.stat.missRate"), (176, "I", 1, "intf.stat.missCounter"),
    (180, "H", 1, "robot.power"), (182, "H", 1, "robot.control"), (184, "H", 1, "robot.error"),
    (186, "H", 1, "robot.warning"), (188, "f", 7, "robot.temperature"),
    (216, "f", 7, "data.msrJntPos"), (244, "f", 12, "data.msrCartPos"),
    (292, "f", 7, "data.cmdJntPos"), (320, "f", 7, "data.cmdJntPosFriOffset"),
    (348, "f", 12, "data.cmdCartPos"), (396, "f", 12, "data.cmdCartPosFriOffset"),
    (444, "f", 7, "data.msrJntTrq"), (472, "f", 7, "data.estExtJntTrq"),
    (500, "f", 6, "data.estExtTcpFT"), (524, "f", 42, "data.jacobian"),
    (692, "f", 49, "data.massMatrix"), (888, "f", 7, "data.gravity"),
]
CMD_TABLE = [
    (0, "H", 1, "sendSeqCount"), (2, "H", 1, "reflSeqCount"), (4, "H", 1, "packetSize"),
    (6, "H", 1, "datagramId"), (8, "f", 16, "krl.realData"), (72, "i", 16, "krl.intData"),
    (136, "H", 1, "krl.boolData"), (138, "H", 1, "krl.fill"), (140, "I", 1, "cmd.cmdFlags"),
    (144, "f", 7, "cmd.jntPos"), (172, "f", 12, "cmd.cartPos"), (220, "f", 7, "cmd.addJntTrq"),
    (248, "f", 6, "cmd.addTcpFT"), (272, "f", 7, "cmd.jntStiffness"),
    (300, "f", 7, "cmd.jntDamping"), (328, "f", 6, "cmd.cartStiffness"),
    (352, "f", 6, "cmd.cartDamping"),
]


def _known(char: str, n: int, k: int) -> list[float | int]:
    # distinctive values exactly representable in the type
    if char == "f":
        return [float(k * 100 + i) + 0.25 for i in range(n)]
    if char == "i":
        return [-(k * 100 + i) for i in range(n)]
    return [(k * 7 + i) % 60000 + 1 for i in range(n)]


def test_sizes_and_formats() -> None:
    assert C.MSR_STRUCT.size == 916 == C.MSR_SIZE
    assert C.CMD_STRUCT.size == 376 == C.CMD_SIZE
    assert C.MSR_FORMAT == "<HHHH16f16iHHfHHfffffffIHHHH7f7f12f7f7f12f12f7f7f6f42f49f7f"
    assert C.CMD_FORMAT == "<HHHH16f16iHHI7f12f7f6f7f7f6f6f"
    assert C.MSR_ID == 0x2006 and C.CMD_ID == 0x1005
    # the layout ends exactly at the datagram size
    off, _, n = C.MSR_LAYOUT["data.gravity"]
    assert off + 4 * n == 916
    off, _, n = C.CMD_LAYOUT["cmd.cartDamping"]
    assert off + 4 * n == 376


@pytest.mark.parametrize("table,writer_cls,layout", [
    (MSR_TABLE, C.MsrWriter, C.MSR_LAYOUT), (CMD_TABLE, C.CmdWriter, C.CMD_LAYOUT)])
def test_every_field_lands_at_its_documented_offset(table, writer_cls, layout) -> None:
    w = writer_cls()
    skip = {"packetSize", "datagramId"}
    for k, (off, char, n, name) in enumerate(table):
        assert layout[name][0] == off, name
        if name in skip:
            continue
        vals = _known(char, n, k)
        w.set(name, vals[0] if n == 1 else vals)
    data = bytes(w.pack())
    for k, (off, char, n, name) in enumerate(table):
        got = list(struct.unpack_from(f"<{n}{char}", data, off))
        if name == "packetSize":
            assert got == [len(data)]
        elif name == "datagramId":
            assert got == [C.MSR_ID if writer_cls is C.MsrWriter else C.CMD_ID]
        else:
            assert got == _known(char, n, k), name


def test_tuple_indices_match_fields() -> None:
    w = C.MsrWriter()
    w.set("intf.quality", int(C.FriQuality.PERFECT))
    w.set("robot.power", 0x7F)
    w.set("data.msrCartPos", [float(i) for i in range(12)])
    w.set("krl.intData", list(range(100, 116)))
    v = C.MSR_STRUCT.unpack_from(w.pack())
    assert v[C.MSR_I_QUALITY] == 3 and v[C.MSR_I_POWER] == 0x7F
    assert list(v[C.MSR_S_MSR_CART]) == [float(i) for i in range(12)]
    assert v[C.I_KRL_INT0 + C.KRL_INT_STATE] == 115
    c = C.CmdWriter()
    c.set("cmd.cmdFlags", C.FLAGS_FOR_MODE[C.ControlMode.CART_IMPEDANCE])
    c.set("cmd.cartStiffness", [1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    cv = C.CMD_STRUCT.unpack_from(c.pack())
    assert cv[C.CMD_I_FLAGS] == 0x0100 | 0x0400 | 0x1000 | 0x2000
    assert list(cv[C.CMD_S_CART_STIFF]) == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]


def test_byte_order_little_endian() -> None:
    w = C.CmdWriter()
    w.set("sendSeqCount", 0x0102)
    w.set("krl.realData", [3.1415927410125732] + [0.0] * 15)
    b = bytes(w.pack())
    assert b[0:2] == b"\x02\x01"
    assert struct.unpack_from("<I", b, 8)[0] == C.BYTE_ORDER_CHECK
    assert b[4:8] == struct.pack("<HH", 376, 0x1005)


def test_flags_per_mode() -> None:
    F = C.CmdFlags
    assert C.FLAGS_FOR_MODE[C.ControlMode.JOINT_POSITION] == 0x0001
    assert C.FLAGS_FOR_MODE[C.ControlMode.CART_IMPEDANCE] == 0x3500
    assert C.FLAGS_FOR_MODE[C.ControlMode.JOINT_IMPEDANCE] == int(
        F.JNTPOS | F.JNTSTIFF | F.JNTDAMP | F.JNTTRQ) == 0x0035


def test_sequence_counter_wraps() -> None:
    assert C.seq_next(65535) == 0
    assert C.seq_next(0) == 1
    assert C.seq_diff(0, 65535) == 1
    assert C.seq_diff(3, 65534) == 5
    assert C.seq_diff(65535, 0) == -1
    w = C.CmdWriter()
    w.set("sendSeqCount", 65535)
    w.pack()
    w.set("sendSeqCount", C.seq_next(65535))
    assert struct.unpack_from("<H", bytes(w.pack()), 0)[0] == 0
    with pytest.raises(struct.error):
        w.set("sendSeqCount", 65536)
        w.pack()


def test_validation_rejects_size_and_id() -> None:
    good = bytes(C.MsrWriter().pack())
    assert C.validate_msr(good, len(good)) == C.Reject.OK
    assert C.validate_msr(good[:915], 915) == C.Reject.SIZE
    assert C.validate_msr(good + b"\0", 917) == C.Reject.SIZE
    bad_id = bytearray(good)
    struct.pack_into("<H", bad_id, 6, C.CMD_ID)
    assert C.validate_msr(bad_id, 916) == C.Reject.DATAGRAM_ID
    bad_size = bytearray(good)
    struct.pack_into("<H", bad_size, 4, 915)
    assert C.validate_msr(bad_size, 916) == C.Reject.PACKET_SIZE_FIELD
    cmd = bytes(C.CmdWriter().pack())
    assert C.validate_cmd(cmd, 376) == C.Reject.OK
    assert C.validate_msr(cmd, 376) == C.Reject.SIZE
    assert C.validate_cmd(good, 916) == C.Reject.SIZE
    with pytest.raises(C.FriFormatError) as ei:
        C.decode_msr(bytes(bad_id))
    assert ei.value.reason == C.Reject.DATAGRAM_ID
    with pytest.raises(C.FriFormatError):
        C.decode_cmd(b"\0" * 10)
    d = C.decode_cmd(cmd)
    assert d.get("packetSize") == 376 and d.send_seq == 0


def test_pack_reuses_buffer() -> None:
    w = C.CmdWriter()
    v1 = w.pack()
    w.values[C.I_SEND_SEQ] = 9
    v2 = w.pack()
    assert v1.obj is v2.obj is w.buf and bytes(v1)[0] == 9
