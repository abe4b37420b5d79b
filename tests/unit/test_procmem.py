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


@linux
def test_proportional_size_splits_a_page_between_the_processes_that_map_it() -> None:
    """A 32 MB segment touched by this process and by a child: each holds about half of it
    in its PSS, while both count all of it in their resident memory."""
    import subprocess

    from duav.runtime.procmem import read_pss

    other = shared_memory.SharedMemory(create=True, size=8 * 2**20)  # shared memory of ours
    np.ndarray((other.size,), np.uint8, buffer=other.buf)[:] = 1  # that no child maps
    shm = shared_memory.SharedMemory(create=True, size=32 * 2**20)
    try:
        view = np.ndarray((shm.size,), np.uint8, buffer=shm.buf)
        view[:] = 3
        alone = read_pss()
        # the child maps the segment's file itself (an attached SharedMemory would be
        # unlinked by the child's resource tracker at its exit, before Python 3.13)
        code = ("import mmap, sys\nimport numpy as np\n"
                f"f = open('/dev/shm/{shm.name.lstrip('/')}', 'r+b')\n"
                "m = mmap.mmap(f.fileno(), 0)\n"
                "assert int(np.frombuffer(m, np.uint8).sum()) > 0\n"
                "print('mapped', flush=True)\nsys.stdin.readline()\n")
        child = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE,
                                 stdout=subprocess.PIPE, text=True)
        try:
            assert child.stdout is not None and child.stdout.readline().strip() == "mapped"
            shared = read_pss()
            theirs = read_pss(child.pid)
            # this process may hold other shared memory (earlier tests' Zenoh pools): judge
            # the change, half of the 32 MB moved to the child
            assert alone.pss_shmem_mb > 30.0
            assert 14.0 < alone.pss_shmem_mb - shared.pss_shmem_mb < 18.0, (alone, shared)
            assert 14.0 < theirs.pss_shmem_mb < 18.0, theirs
            assert read_memory(child.pid).shmem_mb > 30.0  # resident: all of it
            assert shared.pss_mb <= read_memory().rss_mb
        finally:
            child.communicate("\n", timeout=30)
        del view
    finally:
        shm.close()
        shm.unlink()
        other.close()
        other.unlink()
    with pytest.raises(ProcessLookupError):
        read_pss(2**22 + 12345)


def test_trim_env_is_validated_naming_the_variable_and_value() -> None:
    from duav.runtime.procmem import TRIM_ENV, MallocTrimmer

    assert MallocTrimmer.from_env({}) is None
    assert MallocTrimmer.from_env({TRIM_ENV: " "}) is None
    assert MallocTrimmer.from_env({TRIM_ENV: "0"}) is None
    t = MallocTrimmer.from_env({TRIM_ENV: "30"})
    assert t is not None and t.period_s == 30.0
    for bad in ("abc", "-1", "nan"):
        with pytest.raises(ValueError, match=rf"{TRIM_ENV}=.*{bad}.*allowed"):
            MallocTrimmer.from_env({TRIM_ENV: bad})


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc malloc_trim")
def test_trim_returns_a_fragmented_heaps_free_pages_and_counts_them() -> None:
    """40 MB of 64 kB heap chunks (below glibc's mmap threshold), every one but each 16th
    freed: the kept ones pin the heap, so its top cannot shrink and RssAnon stays up; a
    trim gives the free pages between them back -- and counts them."""
    import ctypes
    import ctypes.util

    from duav.runtime.procmem import MallocTrimmer

    trimmer = MallocTrimmer(60.0)
    if not trimmer.available:
        pytest.skip("no malloc_trim in this libc")
    libc = ctypes.CDLL(ctypes.util.find_library("c"))
    libc.malloc.restype = ctypes.c_void_p
    libc.malloc.argtypes = [ctypes.c_size_t]
    libc.free.argtypes = [ctypes.c_void_p]
    size, n = 64 * 1024, 640
    ptrs = [libc.malloc(size) for _ in range(n)]
    try:
        for p in ptrs:
            ctypes.memset(p, 1, size)  # resident
        kept = ptrs[::16]
        for i, p in enumerate(ptrs):
            if i % 16:
                libc.free(p)
        before = read_memory().anon_mb
        assert trimmer.maybe_trim(1000.0)
        after = read_memory().anon_mb
        assert before - after > 25, (before, after)  # ~37 MB of free chunks between
        assert trimmer.stats()["trims"] == 1 and trimmer.released_mb > 25
        assert not trimmer.maybe_trim(1030.0)  # within its period: no second trim
        assert trimmer.maybe_trim(1060.0)
    finally:
        for p in kept:
            libc.free(p)
