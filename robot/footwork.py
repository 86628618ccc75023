"""Walks planned in a process of their own, for the live robot.

placo's footstep planner and walk pattern generator (robot.stepping.plan_walk) take 0.1-3 s
and hold the interpreter lock all along: planned in the control loop's process, even on
another thread, they would stall every control tick for that long. `FootworkPlanner`
plans them in a spawned child instead: `request(...)` sends the robot's measured soles, its
CoM and the stance to walk to, and returns at once; `poll()` gives the walk once it is
planned, as a `SampledWalk`: the plan's targets sampled every 10 ms (picklable, where
placo's trajectory is not), queried like robot.stepping.WalkPlan.

    planner = FootworkPlanner()                       # the child starts (placo loads there)
    ticket = planner.request(T_left, T_right, com_m, (T_left_goal, T_right_goal))
    ...                                               # control ticks go on
    done = planner.poll()                             # None until planned: (ticket, SampledWalk | error text)
    planner.close()
"""

from __future__ import annotations

import logging
import math
import multiprocessing
from dataclasses import dataclass

import numpy as np

from engine import rotations as rot
from engine.errors import EgoPriMoError
from robot.control import StepTargets
from robot.stepping import StepConfig, WalkPlan, WalkPlanError

log = logging.getLogger(__name__)

SAMPLE_DT_S = 0.01  # a sampled walk's resolution (the control tick is 4 ms; targets are interpolated)
START_TIMEOUT_S = 60.0


@dataclass(frozen=True)
class SampledWalk:
    """A planned walk, sampled: per sample k (time k * SAMPLE_DT_S from the walk's start)
    the two soles' poses and velocities, the supports, the capture point and ZMP and the
    trunk orientation. `targets(t_s)` interpolates positions linearly and takes the nearest
    sample's orientations and supports; after the end the walk stands where it ended."""

    soles: np.ndarray  # (K, 2, 4, 4) left, right sole-centre targets, world
    sole_velocities_m_s: np.ndarray  # (K, 2, 3)
    supports: np.ndarray  # (K, 2) bool
    dcm_xy_m: np.ndarray  # (K, 2)
    zmp_xy_m: np.ndarray  # (K, 2)
    R_world_trunk: np.ndarray  # (K, 3, 3)
    duration_s: float
    n_steps: int  # footsteps taken (the two starting feet are not steps)

    @classmethod
    def from_plan(cls, plan: WalkPlan) -> SampledWalk:
        times = np.arange(int(np.ceil(plan.duration_s / SAMPLE_DT_S)) + 1) * SAMPLE_DT_S
        targets = [plan.targets(min(t, plan.duration_s)) for t in times]
        return cls(soles=np.array([t.T_world_sole for t in targets]),
                   sole_velocities_m_s=np.array([t.v_world_sole_m_s for t in targets]),
                   supports=np.array([t.supports for t in targets], bool),
                   dcm_xy_m=np.array([t.dcm_xy_m for t in targets]), zmp_xy_m=np.array([t.zmp_xy_m for t in targets]),
                   R_world_trunk=np.array([t.R_world_trunk for t in targets]), duration_s=float(plan.duration_s),
                   n_steps=plan.n_steps)

    def targets(self, t_s: float) -> StepTargets:
        u = min(max(t_s, 0.0), self.duration_s) / SAMPLE_DT_S
        k = min(int(u), len(self.soles) - 2)
        a = u - k
        near = k if a < 0.5 else k + 1
        soles = self.soles[near].copy()
        soles[:, :3, 3] = (1 - a) * self.soles[k, :, :3, 3] + a * self.soles[k + 1, :, :3, 3]
        lerp = lambda x: (1 - a) * x[k] + a * x[k + 1]  # noqa: E731
        velocities = lerp(self.sole_velocities_m_s)
        return StepTargets(T_world_sole=(soles[0], soles[1]), v_world_sole_m_s=(velocities[0], velocities[1]),
                           supports=(bool(self.supports[near, 0]), bool(self.supports[near, 1])),
                           dcm_xy_m=lerp(self.dcm_xy_m), zmp_xy_m=lerp(self.zmp_xy_m),
                           R_world_trunk=self.R_world_trunk[near])

    def end_soles(self) -> tuple[np.ndarray, np.ndarray]:
        """(left, right) (4, 4) where the walk leaves the feet."""
        return self.soles[-1, 0], self.soles[-1, 1]


@dataclass(frozen=True)
class StandStill:
    """Standing where the soles are for duration_s, as a walk's targets: both feet support,
    the capture point and ZMP at their middle, the trunk upright along their heading. The
    live robot does this before a walk when it is not at rest: the follower, stepping,
    brings the legs and arms to the stand pose, and the walk then starts from there."""

    soles: tuple[np.ndarray, np.ndarray]  # (left, right) (4, 4) flattened sole poses, world
    duration_s: float
    n_steps: int = 0

    def targets(self, t_s: float) -> StepTargets:
        left, right = self.soles
        mid = 0.5 * (left[:2, 3] + right[:2, 3])
        yaws = [math.atan2(T[1, 0], T[0, 0]) for T in (left, right)]
        heading = math.atan2(sum(map(math.sin, yaws)), sum(map(math.cos, yaws)))
        return StepTargets(T_world_sole=(left, right), v_world_sole_m_s=(np.zeros(3), np.zeros(3)),
                           supports=(True, True), dcm_xy_m=mid.copy(), zmp_xy_m=mid.copy(),
                           R_world_trunk=rot.rotation_about_z(heading))


class FootworkPlannerError(EgoPriMoError, RuntimeError):
    """The footwork planner's process could not start (the message says why)."""


class FootworkPlanner:
    """plan_walk in a spawned child (see the module doc); one request at a time, the
    latest wins: a request made while another is planned replaces it (its answer is
    dropped)."""

    def __init__(self, config: StepConfig = StepConfig()):
        self.config = config
        context = multiprocessing.get_context("spawn")  # fork would copy the control loop's threads and GL state
        self._conn, child = context.Pipe(duplex=True)
        self._process = context.Process(target=_serve, args=(child,), name="egoprimo-footwork", daemon=True)
        self._process.start()
        child.close()
        try:
            ready = self._conn.poll(START_TIMEOUT_S) and self._conn.recv() == "ready"
        except EOFError:
            ready = False
        if not ready:
            self._process.kill()
            raise FootworkPlannerError(
                f"the footwork planner's process did not start within {START_TIMEOUT_S:g} s (exit code "
                f"{self._process.exitcode}); a script that starts one (a LiveTracker with stepping) must do it "
                "under `if __name__ == '__main__':` (the child re-imports the script)")
        self._next_ticket = 0
        self._waiting: int | None = None  # the ticket of the request in flight

    @property
    def busy(self) -> bool:
        return self._waiting is not None

    def request(self, T_left: np.ndarray, T_right: np.ndarray, com_world_m: np.ndarray,
                goal: tuple[np.ndarray, np.ndarray]) -> int:
        """Plan a walk from the measured soles (4, 4) and CoM (3,) to the goal stance (left,
        right sole poses); returns its ticket at once."""
        self._next_ticket += 1
        self._waiting = self._next_ticket
        self._conn.send((self._next_ticket, np.asarray(T_left, float), np.asarray(T_right, float),
                         np.asarray(com_world_m, float), (np.asarray(goal[0], float), np.asarray(goal[1], float)),
                         self.config))
        return self._next_ticket

    def cancel(self) -> None:
        """Forget the request in flight (its answer is dropped when it comes)."""
        self._waiting = None

    def poll(self) -> tuple[int, SampledWalk | str] | None:
        """The latest request's answer once it is ready: (ticket, SampledWalk) or (ticket, why
        it could not be planned); None while planning (or with nothing asked)."""
        while self._conn.poll(0):
            ticket, result = self._conn.recv()
            if ticket == self._waiting:
                self._waiting = None
                return ticket, result
        return None

    def close(self) -> None:
        try:
            self._conn.send(None)
        except (OSError, BrokenPipeError):
            pass
        self._process.join(timeout=5.0)
        if self._process.is_alive():
            self._process.kill()
        self._conn.close()


def _serve(conn) -> None:
    import os

    from robot.stepping import plan_walk

    # placo's C++ prints two warnings per plan ("Can't find trunk frames ..."): not on the REPL's terminal.
    # What goes wrong in a plan comes back through the pipe.
    quiet = os.open(os.devnull, os.O_WRONLY)
    os.dup2(quiet, 1)
    os.dup2(quiet, 2)
    conn.send("ready")
    while True:
        try:
            request = conn.recv()
        except (EOFError, OSError):
            return
        if request is None:
            return
        ticket, T_left, T_right, com, goal, config = request
        try:
            result: SampledWalk | str = SampledWalk.from_plan(plan_walk(T_left, T_right, com, [goal], config))
        except WalkPlanError as error:
            result = str(error)
        except Exception as error:  # the planner must outlive one bad request
            result = f"{type(error).__name__}: {error}"
        try:
            conn.send((ticket, result))
        except (OSError, BrokenPipeError):
            return

