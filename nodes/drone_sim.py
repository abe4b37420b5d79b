"""Drone simulator: marker + IMU as one rigid body; publishes the IMU and (as truth) the pose.

Publishes what a real IMU driver publishes on ``imu`` (raw accel/gyro in the body
frame and the AHRS quaternion), and simulation truth on ``truth`` (``sim/drone``),
which only simulators, the recorder and evaluation may read.

It also simulates the grabber's physics (:mod:`duav.sim.grabber`): with the flange truth
on ``arm`` (``sim/arm``) and the grabber commands on ``grabber`` (``arm/grabber``) wired,
the drone is held once the true flange is within the grabber's tolerance of the true
marker, moves with the arm, and flies off and back when released.
"""

from __future__ import annotations

import time

from pydantic import BaseModel, ConfigDict, Field

from duav.runtime.node import Node, Rx, run_node
from duav.sim.drone import DroneConfig
from duav.sim.grabber import DockedDrone, GrabberConfig, ReturnFlightConfig
from duav.sim.imu import ImuConfig, ImuSim
from schemas import GrabberCommand, ImuSample, SimArm, SimDrone


class DroneSimConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    drone: DroneConfig = Field(default_factory=DroneConfig)
    imu: ImuConfig = Field(default_factory=ImuConfig)
    grabber: GrabberConfig = Field(default_factory=GrabberConfig)
    flight: ReturnFlightConfig = Field(default_factory=ReturnFlightConfig)
    truth_every: int = Field(default=2, ge=1, le=100,
                             description="publish truth with every Nth IMU sample "
                             "(200 Hz IMU / 2 = 100 Hz truth, at the same instants)")
    occlusions_s: list[tuple[float, float]] = Field(
        default_factory=list, description="time windows [start, end] s after start, occluded")
    imu_paused: bool = Field(default=False, description="publish no IMU sample while set (a "
                             "fault to inject at run time: an IMU gap; truth goes on)")
    occlude_y_band_m: tuple[float, float] | None = Field(
        default=None, description="occluded while the marker's y in g is inside this band "
        "(the thesis experiment: an occluder between A and B)")


class DroneSimNode(Node):
    """Seeded drone motion and IMU: the same seed gives the same motion and noise."""

    Config = DroneSimConfig
    INPUTS = ()  # optional: arm (sim/arm) and grabber (arm/grabber) for the grabber physics
    OUTPUTS = ("imu", "truth")

    def setup(self) -> None:
        c = self.config
        self.sim: DockedDrone | None = None
        self.imu = ImuSim(c.imu)
        self.advertise("imu")
        self.advertise("truth")
        if "arm" in self.spec.inputs:
            self.subscribe("arm", SimArm, self.on_arm)
        if "grabber" in self.spec.inputs:
            self.subscribe("grabber", GrabberCommand, self.on_grabber)
        self.grabber = "arm" in self.spec.inputs and "grabber" in self.spec.inputs
        self.n = 0
        self.timer(1.0 / c.imu.rate_hz, self.on_tick)
        self.extra_health["yaw_offset_rad"] = self.imu.yaw_offset_rad

    def _sim(self, now_ns: int) -> DockedDrone:
        if self.sim is None:
            # Time zero of the motion is the first tick after graph start.  A restarted
            # simulator resumes the same trajectory (the drone did not teleport because its
            # simulator process died): time zero is then the graph's start.
            t0 = self.spec.graph_started_ns if self.spec.restarts else None
            c = self.config
            self.sim = DockedDrone(c.drone, c.grabber, c.flight,
                                   t0_ns=t0 if t0 is not None else now_ns)
        return self.sim

    def on_arm(self, m: SimArm, rx: Rx) -> None:
        if self.sim is not None:
            self.sim.on_flange(m.stamp_ns, m.g_T_h)

    def on_grabber(self, m: GrabberCommand, rx: Rx) -> None:
        self._sim(rx.recv_ns).command(m.engaged, rx.recv_ns)

    def on_tick(self) -> None:
        # One truth evaluation per tick serves the IMU sample and, every Nth tick, the truth.
        now = time.time_ns()
        sim = self._sim(now)
        tr = sim.truth(now)
        while sim.events:
            stamp, what, g_T_m = sim.events.popleft()
            where = [round(float(x), 3) for x in g_T_m[:3, 3]]
            self.event(f"drone {'grabbed' if what == 'grab' else 'released'} at {where}",
                       what=what, stamp_ns=stamp, grabs=sim.grabs, releases=sim.releases,
                       **({"flight": sim.last_flight} if what == "release" else {}))
        s = self.imu.sample(now, tr)
        if self.config.imu_paused:
            self.count("imu_paused")
        else:
            self.publish("imu", ImuSample(stamp_ns=now, accel_i=s.accel_i, gyro_i=s.gyro_i,
                                          q_w_i=s.q_w_i))
        self.n += 1
        if self.n % self.config.truth_every == 0:
            self.publish("truth", SimDrone(
                stamp_ns=now, g_T_m=tr.g_T_m, g_T_i=tr.g_T_i, v_g=tr.v_g, a_g=tr.a_g,
                omega_i=tr.omega_i, grabber=self.grabber, attached=sim.attached,
                releases=sim.releases,
                occluded=self.occluded(sim.t_s(now), float(tr.g_T_m[1, 3]))))

    def occluded(self, t_s: float, y_m: float) -> bool:
        band = self.config.occlude_y_band_m
        if band is not None and band[0] < y_m < band[1]:
            return True
        return any(a <= t_s < b for a, b in self.config.occlusions_s)


NODE = DroneSimNode

if __name__ == "__main__":
    run_node(NODE)
