"""Large payloads (camera frames) published from the node's own shared-memory pool.

What a 2.7 MB 720p frame costs on ``put`` with zenoh-python 1.10 (measured, issue 15):

* a ``bytes`` payload is copied into a new ``ZBytes`` (zenoh-python's ``ZBytes.new``);
* with shared memory on (Zenoh's default) Zenoh's transport copies a payload that large
  again, into its own pool, for a subscriber on the same host (a received frame arrives
  as SHM: ``sample.payload.as_shm()`` is not None);
* a ``ZShmMut`` buffer from an ``ShmProvider`` is taken as it is (no copy) and reaches a
  same-host subscriber as that shared memory; a subscriber without shared memory (another
  host, a session with it off) gets its bytes, as before.

So writing the encoded payload into a buffer of our pool once (``buf[:] = payload``) saves
a copy and an allocation per frame.  The subscriber side still copies (``to_bytes``): in
this zenoh-python a ``ZBytes`` has no buffer protocol (``memoryview(zbytes)`` raises
TypeError), so a zero-copy view of the received frame is not available -- and the copy is
what lets the decoded image outlive the callback while the pool reuses the buffer.  A
buffer returns to the pool once every receiver has dropped it (its shared-memory
reference count); :meth:`ShmPool.payload` garbage-collects the pool when it is full and
falls back to the plain bytes (counted) if that is not enough, if the payload is bigger
than the pool, or where this Zenoh has no shared-memory provider.
"""

from __future__ import annotations

import threading
from typing import Any

import zenoh

try:
    from zenoh import shm as _zshm
except ImportError:  # a build without shared memory
    _zshm = None


class ShmPool:
    """One shared-memory pool of ``pool_bytes``, made at the first payload of at least
    ``min_bytes`` (a node that never publishes one never maps it).

    Attributes
    ----------
    published : int   payloads published from the pool.
    fallbacks : int   payloads of at least ``min_bytes`` sent as plain bytes instead.
    """

    def __init__(self, pool_bytes: int, min_bytes: int) -> None:
        if min_bytes < 1 or pool_bytes < min_bytes:
            raise ValueError(f"shared-memory pool of {pool_bytes} B for payloads of at least "
                             f"{min_bytes} B: need 1 <= min_bytes <= pool_bytes")
        self.pool_bytes = pool_bytes
        self.min_bytes = min_bytes
        self.published = 0
        self.fallbacks = 0
        self._provider: Any = None
        self._usable = _zshm is not None
        self._policy: Any = None
        self._made = threading.Lock()  # publish may run on the loop and on a Zenoh thread

    def payload(self, data: bytes) -> Any:
        """What to ``put`` for ``data``: a pool buffer holding a copy of it, or ``data``
        itself (small, or no room / no shared memory: then counted in ``fallbacks``)."""
        n = len(data)
        if n < self.min_bytes:
            return data
        buf = self._alloc(n) if n <= self.pool_bytes else None
        if buf is None:
            self.fallbacks += 1
            return data
        buf[:] = data
        self.published += 1
        return buf

    def _alloc(self, n: int) -> Any:
        if not self._usable:
            return None
        try:
            if self._provider is None:
                with self._made:
                    if self._provider is None:
                        # a full pool: collect the buffers every receiver has released, then
                        # retry once
                        self._policy = _zshm.GarbageCollect()
                        self._provider = _zshm.ShmProvider.default_backend(self.pool_bytes)
            return self._provider.alloc(n, self._policy)
        except zenoh.ZError:
            return None  # pool full of buffers still held (or it could not be mapped)
        except AttributeError:  # an older zenoh-python without this API: plain bytes
            self._usable = False
            return None
