"""KUKA KRC simulator: the KRC side of FRI 1.0 over UDP, with LWR4+ dynamics and safety.

Runs alone against any FRI remote (``python launcher.py graph.yaml --only krc_sim``).
Publishes arm truth and its own statistics on ``truth`` (``sim/arm``).  Restart the
KRL program after a safety trip with a query on ``<prefix>/sim/krc/command``:
``{"cmd": "restart"}``.
"""

from __future__ import annotations

import json
import time

from pydantic import Field

from duav.runtime.node import Node, run_node
from duav.sim.krc import KrcConfig, KrcSim, run_krc
from schemas import SimArm


class KrcSimNodeConfig(KrcConfig):
    truth_rate_hz: float = Field(default=250.0, gt=0, le=1000)


class KrcSimNode(Node):
    """Sends MSR datagrams at the sample time; publishes truth at ``truth_rate_hz``."""

    Config = KrcSimNodeConfig
    OUTPUTS = ("truth",)

    def setup(self) -> None:
        self.sim = KrcSim(KrcConfig.model_validate(self.config.model_dump(
            exclude={"truth_rate_hz"})))
        self.advertise("truth")
        self.queryable("sim/krc/command", self.on_command)
        self.timer(1.0 / self.config.truth_rate_hz, self.publish_truth)

    def main(self) -> None:
        # The 1 kHz deadline loop owns the thread; events and timers run between periods.
        run_krc(self.sim.cfg, stop=lambda: self.stopping, sim=self.sim,
                on_period=lambda _sim: self.spin_once())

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

    def publish_truth(self) -> None:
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
