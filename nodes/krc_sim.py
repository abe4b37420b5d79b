"""KUKA KRC simulator: the KRC side of FRI 1.0 over UDP, with LWR4+ dynamics and safety.

Runs alone against any FRI remote (``python launcher.py graph.yaml --only krc_sim``).
Publishes arm truth and its own statistics on ``truth`` (``sim/arm``).  Restart the
KRL program after a safety trip with a query on ``<prefix>/sim/krc/command``:
``{"cmd": "restart"}``.

The arm outlives its controller: the joints are kept in ``state_file`` every cycle
(:class:`duav.sim.arm_state.ArmStateFile`, memory-mapped), and a krc_sim restarted by the
launcher starts from them (a real KRC that reboots finds the arm where its brakes held
it), not from the configured start pose.
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

from pydantic import Field

from duav.runtime.node import Node, run_node
from duav.sim.arm_state import ArmStateFile
from duav.sim.krc import KrcConfig, KrcSim, run_krc
from schemas import SimArm


class KrcSimNodeConfig(KrcConfig):
    truth_rate_hz: float = Field(default=250.0, gt=0, le=1000)
    state_file: str = Field(default="", description="where the arm's joints are kept for a "
                            "restart (default: <tmp>/duav-krc-<prefix>-<remote_port>.arm)")
    resume_max_age_s: float = Field(default=60.0, gt=0, le=3600,
                                    description="a saved state older than this is ignored")


_NODE_FIELDS = {"truth_rate_hz", "state_file", "resume_max_age_s"}


class KrcSimNode(Node):
    """Sends MSR datagrams at the sample time; publishes truth at ``truth_rate_hz``."""

    Config = KrcSimNodeConfig
    OUTPUTS = ("truth",)
    # Stopped after the software, as a real KRC outlives it: the remote's ENDCMD is answered,
    # and after a remote's death the trip and the held arm are still published.
    STOP_WAVE = 1

    def setup(self) -> None:
        c = self.config
        self.state_path = Path(c.state_file or Path(tempfile.gettempdir()) /
                               f"duav-krc-{self.prefix}-{c.remote_port}.arm")
        kcfg = KrcConfig.model_validate(c.model_dump(exclude=_NODE_FIELDS))
        self.arm_state = ArmStateFile(self.state_path)
        q = self._saved_joints() if self.spec.restarts else None
        if q is not None:
            kcfg = kcfg.model_copy(update={"start_q_rad": q})
            self.event(f"restarted: the arm resumes from its saved joints ({self.state_path})")
        self.sim = KrcSim(kcfg)
        self._n_truth = 0
        self.advertise("truth")
        self.queryable("sim/krc/command", self.on_command)
        self.timer(1.0 / self.config.truth_rate_hz, self.publish_truth)

    def main(self) -> None:
        # The 1 kHz deadline loop owns the thread; events and timers run between periods.
        run_krc(self.sim.cfg, stop=lambda: self.stopping, sim=self.sim,
                on_period=self._on_period)

    def _on_period(self, sim: KrcSim) -> None:
        self.arm_state.write(time.time_ns(), sim.q)  # where the brakes would hold the arm
        self.spin_once()

    def on_command(self, raw: bytes) -> bytes:
        try:
            cmd = json.loads(raw or b"{}")
        except json.JSONDecodeError as exc:
            return json.dumps({"ok": False, "reason": f"not JSON: {exc}"}).encode()
        if cmd.get("cmd") == "restart":
            self.sim.restart_program()
            self.event("KRL program restarted")
            return json.dumps({"ok": True, "reason": "KRL program restarted"}).encode()
        return json.dumps({"ok": False, "reason": "allowed: {\"cmd\": \"restart\"}"}).encode()

    def _saved_joints(self) -> tuple[float, ...] | None:
        saved = self.arm_state.read()
        if saved is None:
            return None
        stamp_ns, q = saved
        age = (time.time_ns() - stamp_ns) * 1e-9
        return tuple(float(x) for x in q) if age <= self.config.resume_max_age_s else None

    def on_stop(self) -> None:
        # A clean stop ends the run: the next start is a fresh one from the start pose.
        self.arm_state.close(remove=True)

    def publish_truth(self) -> None:
        self._n_truth += 1
        st = self.sim.stats()
        counters = {k: int(v) for k, v in vars(st).items() if isinstance(v, int)}
        bin_us = self.sim.cfg.hist_bin_us
        hist = {f"{i * bin_us:g}": int(n) for i, n in enumerate(self.sim.hist) if n}
        self.publish("truth", SimArm(
            stamp_ns=time.time_ns(), g_T_h=self.sim.g_T_h, joints=self.sim.q.copy(),
            power=st.power, fri_state=st.fri_state, quality=st.quality,
            krl_state=st.krl_state, counters=counters, latency_hist_us=hist))
        self.extra_health.update(quality=st.quality, missed=st.missed, trips=st.trips)


NODE = KrcSimNode

if __name__ == "__main__":
    run_node(NODE)
