"""OMPL planners on the plane: a 2-D real-vector space whose validity is :class:`PlaneValidity`.

Reproducibility: OMPL draws every planner's and sampler's seed from one global generator;
:func:`seed_ompl` resets it (``ompl.util.RNG.setSeed``), and every OMPL object of a query is
created after that call, so the same seed gives the same path in the same process and
across processes. Optimizing planners stop after a fixed number of iterations
(deterministic) or at the time budget, whichever comes first; :class:`SegmentResult` says
which (``terminated_by``), because a run cut by the clock is not reproducible.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ctendo_cli.planning.validity import PlaneValidity

#: CLI name -> OMPL geometric planner class name.
PLANNERS = {
    "rrt": "RRT",
    "rrtconnect": "RRTConnect",
    "rrtstar": "RRTstar",
    "informedrrtstar": "InformedRRTstar",
    "bitstar": "BITstar",
}
#: Planners that keep improving a solution until they are stopped.
OPTIMIZING = frozenset({"rrtstar", "informedrrtstar", "bitstar"})


def _ompl():
    import ompl.base as ob
    import ompl.geometric as og
    import ompl.util as ou

    ou.setLogLevel(ou.LOG_NONE)  # OMPL's console chatter is not for our users
    return ob, og, ou


def seed_ompl(seed: int) -> None:
    """Reset OMPL's global seed generator (OMPL refuses 0, so seeds are shifted by one)."""
    _, _, ou = _ompl()
    ou.RNG.setSeed(int(seed) % 2_147_483_646 + 1)


@dataclass
class SegmentResult:
    """One planning query's outcome.

    ``xy`` (M, 2) plane mm: the planner's path (None if unsolved). ``time_s``: solve wall
    time; ``first_solution_s``: time of the first solution (== time_s for rrt/rrtconnect);
    ``terminated_by``: "solution", "iterations" or "time".
    """

    xy: np.ndarray | None
    solved: bool
    time_s: float
    first_solution_s: float
    length_mm: float
    first_length_mm: float
    iterations: int
    terminated_by: str


class PlaneSpace:
    """An OMPL space over the clearance image's extent with our validity checks.

    Parameters
    ----------
    validity : state/motion checks on the plane.
    """

    def __init__(self, validity: PlaneValidity):
        ob, og, _ = _ompl()
        self.validity = validity
        self.space = ob.RealVectorStateSpace(2)
        bounds = ob.RealVectorBounds(2)
        lo, hi = validity.clearance.low, validity.clearance.high
        for d in range(2):
            bounds.setLow(d, float(lo[d]))
            bounds.setHigh(d, float(hi[d]))
        self.space.setBounds(bounds)
        self.si = ob.SpaceInformation(self.space)
        v = validity

        class _States(ob.StateValidityChecker):
            def isValid(self, s):  # noqa: N802 (OMPL's name)
                return v.state_ok(s[0], s[1])

            def clearance(self, s):
                return v.clearance.at(s[0], s[1]) - v.required_mm

        class _Motions(ob.MotionValidator):
            def checkMotion(self, a, b, *_):  # noqa: N802 (OMPL's name)
                return v.motion_ok(a[0], a[1], b[0], b[1])

        # keep Python references: OMPL holds them through nanobind without owning them
        self._checker = _States(self.si)
        self._motions = _Motions(self.si)
        self.si.setStateValidityChecker(self._checker)
        self.si.setMotionValidator(self._motions)
        self.si.setup()

    def state(self, xy):
        s = self.si.allocState()
        s[0] = float(xy[0])
        s[1] = float(xy[1])
        return s

    def solve(self, start_xy: np.ndarray, goal_xy: np.ndarray, *, planner: str,
              time_budget_s: float, max_iterations: int, range_mm: float, goal_bias: float,
              stop_at_first: bool = False) -> SegmentResult:
        """Plan start -> goal (plane mm) with ``planner`` (a key of :data:`PLANNERS`).

        ``stop_at_first`` makes optimizing planners return their first solution (used to
        measure time to first solution); ``max_iterations`` bounds their work otherwise.
        """
        ob, og, _ = _ompl()
        if planner not in PLANNERS:
            raise ValueError(f"unknown planner {planner!r}")
        pdef = ob.ProblemDefinition(self.si)
        pdef.setStartAndGoalStates(self.state(start_xy), self.state(goal_xy), 1e-6)
        objective = ob.PathLengthOptimizationObjective(self.si)
        if stop_at_first:
            objective.setCostThreshold(objective.infiniteCost())
        pdef.setOptimizationObjective(objective)
        p = getattr(og, PLANNERS[planner])(self.si)
        if hasattr(p, "setRange") and range_mm > 0:
            p.setRange(float(range_mm))
        if hasattr(p, "setGoalBias"):
            p.setGoalBias(float(goal_bias))
        p.setProblemDefinition(pdef)
        p.setup()

        # (the Python bindings take no intermediate-solution callback, so the termination
        # condition, which OMPL polls every iteration, notices the first solution instead;
        # planners that publish solutions only at the end report NaN here)
        first = {"t": None, "len": float("nan")}
        t0 = time.perf_counter()
        count = {"n": 0, "by": "solution"}
        optimizing = planner in OPTIMIZING and not stop_at_first

        def stop() -> bool:
            count["n"] += 1
            if first["t"] is None and optimizing and pdef.hasExactSolution():
                first["t"] = time.perf_counter() - t0
                first["len"] = float(pdef.getSolutionPath().length())
            if time.perf_counter() - t0 > time_budget_s:
                count["by"] = "time"
                return True
            if optimizing and count["n"] > max_iterations:
                count["by"] = "iterations"
                return True
            return False

        status = p.solve(ob.PlannerTerminationCondition(stop))
        elapsed = time.perf_counter() - t0
        solved = bool(pdef.hasExactSolution()) and "Exact" in str(status)
        if not solved:
            return SegmentResult(None, False, elapsed, float("nan"), float("nan"), float("nan"),
                                 count["n"], count["by"])
        path = pdef.getSolutionPath()
        xy = np.array([[s[0], s[1]] for s in path.getStates()], dtype=float)
        length = float(np.sum(np.linalg.norm(np.diff(xy, axis=0), axis=1)))
        if not optimizing:  # these stop at their first solution
            first["t"], first["len"] = elapsed, length
        elif first["t"] is None:
            first["t"] = float("nan")
        by = count["by"] if optimizing else "solution"
        return SegmentResult(xy, True, elapsed, float(first["t"]), length, float(first["len"]),
                             count["n"], by)
