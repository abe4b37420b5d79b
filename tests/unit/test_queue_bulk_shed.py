"""An input's bounded queue under a byte overflow (a stalled loop): with ``bulk_bytes`` the
oldest big payload (a camera frame) goes first and every small message stays; without it the
oldest goes, small messages with it."""

from __future__ import annotations

import numpy as np

from duav.runtime.node import _Input

BOUND = 10_000


def _inp(bulk: int | None) -> _Input:
    return _Input("keys0", "duav/**", None, lambda *a: None, False, max_queue=10_000,
                  max_queue_bytes=BOUND, bulk_bytes=bulk)


def _feed(inp: _Input, seed: int) -> list[bytes]:
    """Seeded: 300 messages, ~1 in 10 a 3000 B frame, the rest 10-30 B (together < BOUND)."""
    rng = np.random.default_rng(seed)
    sent = []
    for i in range(300):
        size = 3000 if rng.random() < 0.1 else int(rng.integers(10, 30))
        p = i.to_bytes(4, "big") + bytes(size - 4)
        sent.append(p)
        inp.put((p, i, "k"))
    return sent


def test_bulk_shed_keeps_every_small_message() -> None:
    for seed in range(5):
        inp = _inp(bulk=1000)
        sent = _feed(inp, seed)
        kept = [p for p, _t, _k in inp.pending]
        small = [p for p in sent if len(p) < 1000]
        big = [p for p in sent if len(p) >= 1000]
        assert sum(map(len, small)) < BOUND < sum(map(len, sent))
        assert [p for p in kept if len(p) < 1000] == small  # none lost, in order
        kept_big = [p for p in kept if len(p) >= 1000]
        assert kept_big == big[-len(kept_big):] and kept_big  # the newest frames stay
        assert inp.drops == inp.overflow == inp.shed == len(big) - len(kept_big)
        assert inp.pending_bytes == sum(map(len, kept)) <= BOUND
        assert kept == [p for p in sent if p in set(kept)]  # arrival order


def test_without_bulk_the_oldest_goes() -> None:
    inp = _inp(bulk=None)
    sent = _feed(inp, 0)
    kept = [p for p, _t, _k in inp.pending]
    assert kept == sent[-len(kept):]  # a suffix: small messages were lost with the frames
    assert any(len(p) < 1000 for p in sent[:-len(kept)])
    assert inp.shed == 0 and inp.drops == len(sent) - len(kept)
