"""The simulated arm's joints outlive the KRC simulator: a memory-mapped two-slot file."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from duav.sim.arm_state import _SLOT, ArmStateFile


def test_round_trip_and_a_new_process_reads_the_newest_write(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    f = ArmStateFile(tmp_path / "arm")
    assert f.read() is None  # a new file holds no state
    qs = [rng.uniform(-2, 2, 7) for _ in range(5)]
    for i, q in enumerate(qs):
        f.write(1000 + i, q)
    stamp, q = f.read()
    assert stamp == 1004 and np.array_equal(q, qs[-1])
    f.close()  # (a killed process leaves the file as it is)
    g = ArmStateFile(tmp_path / "arm")
    stamp, q = g.read()
    assert stamp == 1004 and np.array_equal(q, qs[-1])
    g.write(2000, qs[0])  # sequence numbers go on from the file's
    assert g.read()[0] == 2000
    g.close(remove=True)
    assert not (tmp_path / "arm").exists()


def test_a_write_torn_by_a_kill_leaves_the_previous_one(tmp_path: Path) -> None:
    p = tmp_path / "arm"
    f = ArmStateFile(p)
    f.write(1, np.ones(7))
    f.write(2, 2 * np.ones(7))
    f.close()
    raw = bytearray(p.read_bytes())
    # the newest write (seq 2) is in slot 0; tear it half-way
    newest = 0 if int.from_bytes(raw[:8], "little") == 2 else 1
    off = newest * _SLOT.size
    raw[off + 40:off + 48] = b"\xff" * 8
    p.write_bytes(bytes(raw))
    stamp, q = ArmStateFile(p).read()
    assert stamp == 1 and np.array_equal(q, np.ones(7))


def test_a_file_of_another_size_is_reset_not_misread(tmp_path: Path) -> None:
    p = tmp_path / "arm"
    p.write_text('{"stamp_ns": 1, "q_rad": [0, 0, 0, 0, 0, 0, 0]}')  # the old JSON state
    f = ArmStateFile(p)
    assert f.read() is None
    assert p.stat().st_size == 2 * _SLOT.size
