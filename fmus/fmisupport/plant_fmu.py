"""FMU adapter of plant.robot: the robot owns its state and integrates (1) inside do_step."""
from __future__ import annotations

from math import isfinite

from fmisupport import Adapter, StepRefused
from plant.integrate import substeps
from plant.profiles import ProfileSpec, make_profile
from plant.robot import RobotParams, advance

CASE1_DISTURBANCE = ProfileSpec(profile="constant", offset=0.5)
# the work one doStep may take: 1e5 RK4 steps are about half a second of CPU here
MAX_SUBSTEPS = 100_000
MIN_H_INT = 1e-9


class PlantAdapter(Adapter):
    def __init__(self, slave, q0: float):
        super().__init__(slave)
        self.add_parameters(RobotParams)
        self.add_parameter("q0", q0, "rad", "initial joint angle q(0)")
        self.add_parameter("qd0", 0.0, "rad/s", "initial joint velocity q'(0)")
        # 1 ms, measured: against 0.1 ms it changes Case II's e_P at 1 ms steps by 6e-11 of its
        # largest value (ndob, occ, wave; the ZOH of tau and f_ext is the error that counts) and
        # saves 10-30 % of a co-simulation's CPU (docs/MODEL.md, section 1)
        self.add_parameter("h_int", 1e-3, "s", "largest internal RK4 step (independent of the communication step)")
        self.add_parameters(ProfileSpec, "d_", CASE1_DISTURBANCE, "disturbance torque d(t): ", "N.m")
        self.add_input("tau", "N.m", "control torque")
        self.add_input("f_ext", "N", "interaction force at the end effector (f_h on the master, f_e on the slave)")
        self.add_output("q", "rad", "joint angle")
        self.add_output("qd", "rad/s", "joint velocity")
        self.add_output("x", "m", "end-effector position x = l q")
        self.add_output("xd", "m/s", "end-effector velocity x' = l q'")
        self.add_output("d", "N.m", "disturbance torque d(t) acting now")

    def initialize(self):
        s = self.slave
        self.model = self.read_record(RobotParams)
        self.disturbance = make_profile(self.read_record(ProfileSpec, "d_"), "d_").value
        if not MIN_H_INT <= s.h_int < float("inf"):
            raise ValueError(f"h_int = {s.h_int!r}: expected a finite internal step of at least {MIN_H_INT} s")
        for name in ("q0", "qd0"):
            if not self.discard_if_not_finite(self.start_time, **{name: getattr(s, name)}):
                raise ValueError(f"{name} = {getattr(s, name)!r}: expected a finite initial value")
        self._publish(self.start_time, s.q0, s.qd0)

    def _publish(self, t: float, q: float, qd: float) -> None:
        s = self.slave
        s.q, s.qd = q, qd
        s.x, s.xd = self.model.l * q, self.model.l * qd
        s.d = self.disturbance(t)

    def do_step(self, current_time, step_size):
        s = self.slave
        # the product first: the exact count only near the bound
        if step_size > MAX_SUBSTEPS * s.h_int and substeps(step_size, s.h_int) > MAX_SUBSTEPS:
            raise StepRefused(f"doStep: communicationStepSize = {step_size!r} s takes {substeps(step_size, s.h_int)} "
                              f"internal steps of h_int = {s.h_int!r} s; at most {MAX_SUBSTEPS} per doStep "
                              "(a shorter communication step or a larger h_int)")
        q, qd = advance(self.model, self.disturbance, current_time, s.q, s.qd, s.tau, s.f_ext, step_size, s.h_int)
        end = current_time + step_size
        if not (isfinite(q) and isfinite(qd)):   # the message only when it is needed
            return self.discard_if_not_finite(end, q=q, qd=qd)
        self._publish(end, q, qd)
        return True
