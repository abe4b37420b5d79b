"""FRI realtime process: an FRI 1.0 remote answering every KRC datagram, on its own core.

No Zenoh and no threads in this process: it creates the shared-memory segment that
``fri_bridge`` attaches to (setpoints in, arm-state ring out), then enters realtime
(gc frozen and disabled, mlockall, pinned to the graph's ``cpu``, SCHED_FIFO at the
graph's priority, /dev/cpu_dma_latency held at 0 — each a warning where refused) and
runs receive → decode → limit → encode → send until SIGTERM, leaving command mode
cleanly (ENDCMD).  Its readiness is announced by the bridge while the loop's
heartbeat in shared memory is fresh.
"""

from __future__ import annotations

import sys

from duav.fri.loop import run
from duav.fri.realtime import enter_realtime
from duav.fri.remote import FriConfig
from duav.fri.shm import FriShm
from duav.runtime.spec import die_with_parent, set_nice, spec_from_env


class FriLoopNode:
    """The realtime loop as a graph node (a plain process: ``ZENOH = False``)."""

    Config = FriConfig
    INPUTS: tuple[str, ...] = ()
    OUTPUTS: tuple[str, ...] = ()
    ZENOH = False


def main() -> int:
    spec = spec_from_env()
    if spec is None:
        print("nodes/fri.py is started by the launcher (or use python -m duav.fri.loop)",
              file=sys.stderr)
        return 2
    die_with_parent()  # SIGTERM -> ENDCMD and a clean exit, even if the launcher was killed
    cfg = FriConfig.model_validate(spec.params)
    shm = FriShm.create(cfg.shm_name, replace=True)
    try:
        nice_w = set_nice(spec.nice) if spec.nice is not None else []  # the fallback's rank
        rt = enter_realtime(cpu=spec.cpu, policy=spec.rt_policy,  # type: ignore[arg-type]
                            priority=max(1, spec.rt_priority))
        for w in (*nice_w, *rt.warnings):
            print(f"[{spec.id}] warning: {w}", file=sys.stderr, flush=True)
        print(f"[{spec.id}] realtime: {', '.join(rt.done) or 'none'}; listening on UDP "
              f"{cfg.listen_host}:{cfg.port} for the KRC at {cfg.krc_host}", flush=True)
        res = run(cfg, shm)
    finally:
        shm.close()
    print(f"[{spec.id}] stopped: {res.cycles} cycles, clean exit {res.clean_exit}, latency "
          f"p50/p99/p99.9/max {res.latency_p50_us:.0f}/{res.latency_p99_us:.0f}/"
          f"{res.latency_p999_us:.0f}/{res.latency_max_us:.0f} us, late {res.late}, "
          f"seq gaps {res.seq_gaps}, malformed {res.malformed}, foreign {res.foreign}",
          flush=True)
    return 0


NODE = FriLoopNode

if __name__ == "__main__":
    raise SystemExit(main())
