"""A trained policy as a planner: it chooses the waypoint, the OAVC cell keeps it safe (issue 16).

The cells (and so the guarantee) are the ``oavc`` planner's: same margins, same views. The
policy sees the observation the learning environment gives (:func:`oavc.env.observation.observe`,
the one function both use) and its action names a point that is projected into the agent's cell
(:func:`oavc.env.observation.waypoints_from_actions`); the MPC keeps every predicted position in
the cell whatever the waypoint. The policy file format is :mod:`oavc.env.policy` (numpy arrays;
any framework can export to it). Without ``policy`` the planner flies the policy shipped with
the package, trained by ``make train`` (README "Learning inside the safe cells").
"""

from __future__ import annotations

from dataclasses import dataclass, field

from pydantic import field_validator

from oavc.env.observation import observe, waypoints_from_actions
from oavc.env.policy import DEFAULT_POLICY, Policy, PolicyError, load_policy
from oavc.options import Field, StrictModel
from oavc.planners.base import CentroidPlanner, PlannerInput, PlannerOutput


class LearnedOptions(StrictModel):
    """``[planner.options]`` of ``learned``."""

    policy: str | None = Field(
        None,
        description="policy file (.npz, format of oavc.env.policy); a relative path is read "
        "from the current directory; absent: the policy shipped with oavc (make train)",
    )

    @field_validator("policy")
    @classmethod
    def _usable(cls, path: str | None) -> str | None:
        """The file exists and is a well-formed policy (checked before any run starts)."""
        try:
            load_policy(DEFAULT_POLICY if path is None else path)
        except PolicyError as exc:
            raise ValueError(str(exc)) from None
        return path


@dataclass(frozen=True)
class LearnedPlanner:
    """The ``oavc`` cells and centroids, the policy's waypoints projected into the cells."""

    policy: Policy
    name: str = "learned"
    obstacle_safe: bool = True
    _cells: CentroidPlanner = field(
        default_factory=lambda: CentroidPlanner(name="oavc", kind="oavc", obstacle_safe=True),
        repr=False,
        compare=False,
    )

    def plan(self, snapshot: PlannerInput) -> PlannerOutput:
        out = self._cells.plan(snapshot)
        interface = self.policy.interface
        actions = self.policy.act(observe(snapshot, out, interface))
        waypoints = waypoints_from_actions(snapshot, out, actions, interface)
        return PlannerOutput(out.cells, out.masses, out.centroids, waypoints)


def make_planner(options: LearnedOptions) -> LearnedPlanner:
    """The ``learned`` planner with the policy of ``options.policy`` (default: the shipped one)."""
    return LearnedPlanner(load_policy(DEFAULT_POLICY if options.policy is None else options.policy))


make_planner.options_model = LearnedOptions
