"""A process's own memory and its shared memory, read apart (duav.runtime.procmem): a real
allocation grows the first, a real shared-memory mapping the second."""

from __future__ import annotations

import os
import sys
from multiprocessing import shared_memory

import numpy as np
import pytest

from duav.runtime.procmem import read_memory

linux = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc/<pid>/status")


@linux
def test_private_pages_count_as_own_memory_and_shared_pages_do_not() -> None:
    before = read_memory()
    own = np.ones(48 * 2**20, np.uint8)  # 48 MB, every page touched
    after_own = read_memory()
    shm = shared_memory.SharedMemory(create=True, size=32 * 2**20)
    try:
        view = np.ndarray((shm.size,), np.uint8, buffer=shm.buf)
        view[:] = 7  # touch every page of the mapping
        after_shm = read_memory()
        assert after_own.anon_mb - before.anon_mb > 40.0
        assert after_shm.shmem_mb - after_own.shmem_mb > 28.0
        assert abs(after_shm.anon_mb - after_own.anon_mb) < 8.0  # not our own memory
        assert after_shm.rss_mb - after_own.rss_mb > 28.0  # but resident all the same
        assert after_shm.rss_mb >= after_shm.anon_mb + after_shm.shmem_mb - 1e-6
        del view
    finally:
        shm.close()
        shm.unlink()
    del own


@linux
def test_another_process_and_a_missing_one() -> None:
    mine = read_memory(os.getpid())
    assert mine.rss_mb > 10.0 and mine.anon_mb > 0.0 and mine.shmem_mb >= 0.0
    with pytest.raises(ProcessLookupError):
        read_memory(2**22 + 12345)  # above pid_max's default ceiling
