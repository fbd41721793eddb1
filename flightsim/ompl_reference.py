"""An independent witness for the feasibility reference: OMPL's Dubins planners on the same world.

:mod:`uasim.flightsim.feasibility` answers "can this aircraft fly this mission here at all?" with our
own hybrid A*. This module asks the same question of OMPL, the Open Motion Planning Library (Sucan,
Moll and Kavraki, "The Open Motion Planning Library", IEEE Robotics & Automation Magazine 19(4),
2012; the ``ompl`` wheels on the package index, an optional extra: ``pip install uasim[reference]``),
so the two can be compared on the same input:

- **State space**: OMPL's ``DubinsStateSpace`` with the aircraft's turn radius v^2 / (g tan phi_max)
  (Dubins, "On curves of minimal length with a constraint on average curvature", American Journal of
  Mathematics 79, 1957): the plan view of level flight at the mission's airspeed, as in our search.
- **Validity**: a state is valid where the world's own clearance query, at the leg's altitude, is at
  least the collision radius plus the margin: the exact geometry, not our search's free-space grid.
  OMPL checks states along each Dubins motion every ``check_m`` metres.
- **Mission**: leg by leg. The goal of leg k is the acceptance disc of target k, a goal region that
  samples positions uniformly in the disc and headings within 90 degrees of the next leg's direction;
  leg k+1 starts from the state in which leg k's path ended. RRT (LaValle, "Rapidly-exploring random
  trees", TR 98-11, 1998) grows the tree; a greedy shortcut (from each state, the farthest later
  state a valid Dubins motion reaches) then shortens the path found.
  When a leg fails, the chain restarts from the first leg (``attempts`` times in all), since another
  arrival at an earlier disc may make the later legs possible.

What the answer means. A chain found is a *witness*: every state along it was checked against the
exact clearance, so the mission is feasible (up to the ``check_m`` spacing). No chain found within the
budget proves nothing, since a sampling planner cannot show that no path exists. So the cross-check
is one-sided: where OMPL finds a witness, our reference must not say ``false``; where our reference
says ``true``, OMPL should usually find a witness too; and the two path lengths can be compared. The
budget is counted in validity checks, not seconds, so a run does not depend on the machine's speed.
The goal samples come from a numpy Generator of ``seed``; OMPL's tree sampler takes its seed once per
process (see :func:`_seed_ompl`).
World frame ENU, metres.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from uasim.errors import InputError
from uasim.flightsim.mission import Mission
from uasim.flightsim.protocols import ClearanceQuery

__all__ = ["OmplWitness", "ompl_witness"]


@dataclass
class OmplWitness:
    """OMPL's answer: ``found`` (a witness chain through every target), the chain's points (K, 3) in
    metres and length (m), the legs solved in the best attempt, the attempts made, the validity checks
    spent and the wall time (s)."""

    found: bool
    path_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    path_length_m: float = math.nan
    legs_solved: int = 0
    legs: int = 0
    attempts: int = 0
    checks: int = 0
    wall_s: float = 0.0


def _import_ompl():
    try:
        from ompl import base as ob
        from ompl import geometric as og
        from ompl import util as ou
    except ImportError:
        raise InputError("the OMPL cross-check needs the 'ompl' package (pip install 'uasim[reference]')") from None
    ou.setLogLevel(ou.LogLevel.LOG_NONE)
    return ob, og, ou


_SEEDED = False
# RRT's longest extension, in turn radii: OMPL's default (a fifth of the space's extent) tries long
# Dubins motions that rarely clear a forest.
RANGE_TURN_RADII = 1.0


def _seed_ompl(ou, rng: np.random.Generator) -> None:
    """Seed OMPL's own generators (its tree's state sampler) from ``rng``. OMPL takes one seed per
    process, before its first generator exists, and draws every later generator's seed from it; so a
    witness search repeats exactly only as the first, or in the same order of calls, in a process."""
    global _SEEDED
    if not _SEEDED:
        ou.RNG.setSeed(int(rng.integers(1, 2**31)))
        _SEEDED = True


def _shortcut(og, si, path):
    """A deterministic shortcut of ``path``: from each kept state, jump to the farthest later state that a
    valid Dubins motion reaches (OMPL's own simplifier draws random shortcuts)."""
    states = [path.getState(i) for i in range(path.getStateCount())]
    kept, i = [states[0]], 0
    while i < len(states) - 1:
        j = len(states) - 1
        while j > i + 1 and not si.checkMotion(states[i], states[j]):
            j -= 1
        kept.append(states[j])
        i = j
    return og.PathGeometric(si, kept)


def ompl_witness(
    clearance: ClearanceQuery,
    mission: Mission,
    *,
    airspeed_mps: float,
    max_bank_rad: float,
    collision_radius_m: float,
    margin_m: float = 1.0,
    check_m: float = 0.5,
    pad_m: float | None = None,
    checks_per_leg: int = 100_000,
    attempts: int = 2,
    seed: int = 0,
) -> OmplWitness:
    """Look for a witness chain through ``mission`` with OMPL (module doc); ``checks_per_leg`` validity
    checks at most for each leg of each attempt. The arguments mean what they mean in
    :func:`uasim.flightsim.feasibility.check_feasibility` (the margin is added to the collision radius)."""
    from uasim.config import check_positive, check_range, check_seed
    from uasim.flightsim.feasibility import check_question

    _, r_col, turn_r = check_question(clearance, mission, airspeed_mps, max_bank_rad, collision_radius_m)
    need = r_col + check_positive("margin_m", margin_m, allow_zero=True)
    check_m = check_range("check_m", check_m, 0.0, 10.0, lo_open=True)
    for name, value in (("checks_per_leg", checks_per_leg), ("attempts", attempts)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise InputError(f"{name} must be a positive integer, got {value!r}")
    check_seed("seed", seed)
    ob, og, ou = _import_ompl()

    t0 = time.perf_counter()
    range_m = RANGE_TURN_RADII * turn_r
    route = mission.route_m()
    origin = np.asarray(mission.origin_m, dtype=float)
    pts = np.vstack([origin[None, :], route])
    pad = pad_m if pad_m is not None else 4.0 * turn_r + 20.0
    space = ob.DubinsStateSpace(turn_r, False)
    lo, hi = pts[:, :2].min(axis=0) - pad, pts[:, :2].max(axis=0) + pad
    bounds = ob.RealVectorBounds(2)
    for axis in (0, 1):
        bounds.setLow(axis, float(lo[axis]))
        bounds.setHigh(axis, float(hi[axis]))
    space.setBounds(bounds)
    extent = float(np.hypot(*(hi - lo)))
    space.setLongestValidSegmentFraction(check_m / extent)

    rng = np.random.default_rng(seed)
    _seed_ompl(ou, rng)
    altitude = [float(origin[2])]  # the altitude the current leg is flown at (a one-element cell)
    checks = [0]

    def valid(state) -> bool:
        checks[0] += 1
        q = np.array([[state.getX(), state.getY(), altitude[0]]])
        return bool(clearance.clearance_m(q)[0] >= need)

    si = ob.SpaceInformation(space)
    si.setStateValidityChecker(valid)
    si.setup()

    class Disc(ob.GoalSampleableRegion):
        """The acceptance disc of a target, sampled with headings toward the next leg."""

        def __init__(self, centre, radius, heading):
            super().__init__(si)
            self.centre, self.radius, self.heading = centre, radius, heading
            self.setThreshold(radius)

        def distanceGoal(self, state):
            return math.hypot(state.getX() - self.centre[0], state.getY() - self.centre[1])

        def sampleGoal(self, state):
            r = self.radius * math.sqrt(rng.random())
            a = 2.0 * math.pi * rng.random()
            state.setX(self.centre[0] + r * math.cos(a))
            state.setY(self.centre[1] + r * math.sin(a))
            state.setYaw(self.heading + rng.uniform(-0.5 * math.pi, 0.5 * math.pi))

        def maxSampleCount(self):
            return 1 << 30

    acceptance = mission.acceptance_radius_m
    n_legs = len(route)
    best_solved, best_path = 0, None
    made = 0
    for attempt in range(attempts):
        made = attempt + 1
        start = space.allocState()
        start.setX(float(origin[0]))
        start.setY(float(origin[1]))
        start.setYaw(mission.start_heading_rad())
        altitude[0] = float(origin[2])
        chain = [np.array([[origin[0], origin[1], origin[2]]])]
        solved = 0
        for k in range(n_legs):
            target = route[k]
            following = route[k + 1] if k + 1 < n_legs else None
            heading = (math.atan2(following[1] - target[1], following[0] - target[0]) if following is not None
                       else math.atan2(target[1] - chain[-1][-1, 1], target[0] - chain[-1][-1, 0]))
            altitude[0] = float(target[2])
            if not valid(start):
                break
            pdef = ob.ProblemDefinition(si)
            pdef.addStartState(start)
            pdef.setGoal(Disc((float(target[0]), float(target[1])), acceptance, heading))
            planner = og.RRT(si)
            planner.setGoalBias(0.1)
            planner.setRange(range_m)
            planner.setProblemDefinition(pdef)
            planner.setup()
            limit = checks[0] + checks_per_leg
            planner.solve(ob.PlannerTerminationCondition(lambda: checks[0] >= limit or pdef.hasExactSolution()))
            if not pdef.hasExactSolution():
                break
            path = _shortcut(og, si, pdef.getSolutionPath())
            path.interpolate(max(2, int(math.ceil(path.length() / check_m)) + 1))
            xy = np.array([[path.getState(i).getX(), path.getState(i).getY()] for i in range(path.getStateCount())])
            chain.append(np.column_stack([xy[1:], np.full(xy.shape[0] - 1, altitude[0])]))
            end = path.getState(path.getStateCount() - 1)
            start = space.allocState()
            start.setX(end.getX())
            start.setY(end.getY())
            start.setYaw(end.getYaw())
            solved += 1
        if solved > best_solved or best_path is None:
            best_solved, best_path = solved, chain
        if solved == n_legs:
            break
    found = best_solved == n_legs
    path3 = np.vstack(best_path) if found else np.zeros((0, 3))
    length = float(np.sum(np.hypot(np.diff(path3[:, 0]), np.diff(path3[:, 1])))) if found else math.nan
    return OmplWitness(found, path3, length, best_solved, n_legs, made, checks[0], time.perf_counter() - t0)
