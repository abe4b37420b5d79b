"""A node input's bounded queue through put/pop: bulk first over the byte bound (seeded),
the count bound, keep_last and the loop's wake-up tokens."""

from __future__ import annotations

import numpy as np

from duav.runtime.node import _Input

BULK_BYTES = 256 * 1024


def _inp(max_queue: int, max_bytes: int, keep_last: bool = False) -> _Input:
    return _Input("x", "t/x", None, lambda *_: None, keep_last, max_queue, max_bytes,
                  bulk_bytes=BULK_BYTES)


def test_over_the_byte_bound_images_are_dropped_and_every_small_message_is_kept() -> None:
    rng = np.random.default_rng(11)
    inp = _inp(max_queue=10_000, max_bytes=8 * BULK_BYTES)
    small_in, big_in = [], 0
    for i in range(3000):
        if rng.random() < 0.1:
            inp.put((b"I" * (BULK_BYTES + int(rng.integers(0, 1000))), i, "t/image"))
            big_in += 1
        else:
            p = i.to_bytes(4, "big") + b"s" * int(rng.integers(0, 200))
            inp.put((p, i, "t/small"))
            small_in.append(p)
        assert inp.pending_bytes <= inp.max_queue_bytes or len(inp.pending) == 1
    out = []
    while True:
        inp.tokens += 1  # (the loop's token for this pop)
        item, _ = inp.pop()
        if item is None:
            break
        out.append(item)
    small_out = [p for p, _t, k in out if k == "t/small"]
    assert small_out == small_in  # all of them, in order
    big_out = sum(1 for *_x, k in out if k == "t/image")
    assert 0 < big_out <= 8 and inp.drops == big_in - big_out == inp.overflow
    assert inp.pending_bytes == 0 and inp.shed == inp.drops
    assert [t for _p, t, _k in out] == sorted(t for _p, t, _k in out)  # FIFO kept


def test_over_the_count_bound_the_oldest_goes_whatever_its_size() -> None:
    inp = _inp(max_queue=3, max_bytes=2**40)
    for i in range(5):
        inp.put((bytes([i]) * (BULK_BYTES if i == 0 else 10), i, "t/k"))
    assert [t for _p, t, _k in inp.pending] == [2, 3, 4] and inp.drops == 2


def test_keep_last_holds_the_newest_only_and_counts_superseded_not_overflow() -> None:
    inp = _inp(max_queue=1, max_bytes=2**40, keep_last=True)
    wakes = [inp.put((bytes([i]), i, "t/k")) for i in range(4)]
    assert wakes == [True, False, False, False]  # one token waits for the one item
    item, dropped = inp.pop()
    assert item is not None and item[1] == 3 and dropped == 3 and inp.overflow == 0
