"""Message loss bursts: every copy sent during stated intervals is lost (stage message).

Every copy that a listed agent (all agents when ``agents`` is absent) broadcasts at a time inside
one of the ``intervals`` ``[start, end)`` (s, by its send stamp) is lost, on top of the link's own
independent losses (:mod:`oavc.link`): a jammed channel, a drone behind a wall. The receivers'
information on those senders ages through the burst; once it is older than the margin's age
bound (``LinkModel.age_bound``, i.e. a burst longer than ``max_lost`` broadcasts) the receiver
holds its previous cell and plan (the loop's ``stale_holds``) until fresh copies arrive, so the
communication margin never has to cover an age it was not derived for.
"""

from __future__ import annotations

from pydantic import Field

from oavc.faults.base import Context, EffectSpec, Stage, in_intervals
from oavc.faults.target_dropout import TargetDropout, TargetDropoutOptions
from oavc.link import Messages


class LossBurstOptions(TargetDropoutOptions):
    """``[faults.loss_burst]``: the intervals (s, by send stamp) and the silenced senders."""

    intervals: tuple[tuple[float, float], ...] = Field(
        (),
        description="[start, end) pairs, s: every copy sent inside one is lost",
    )
    agents: tuple[int, ...] | None = Field(
        None, description="senders whose copies are lost (indices); absent: every agent"
    )


class LossBurst(TargetDropout):
    """Drop the copies the silenced senders (``affected``) sent inside an interval.

    The schedule (intervals, s, and the agents' mask) is a target dropout's, applied to the
    send stamps of the messages instead of the sensing times.

    Parameters
    ----------
    options : LossBurstOptions
        The intervals (s) and the senders.
    context : Context
        Number of agents.
    """

    def __init__(self, options: LossBurstOptions, context: Context):
        super().__init__(options, context)
        self.lost = 0  # copies this burst has dropped

    def __call__(self, t: float, messages: Messages) -> Messages:
        """The batch without the copies sent inside a burst by a silenced sender."""
        lost = in_intervals(self.intervals, messages.sent) & self.affected[messages.sender]
        if not lost.any():
            return messages
        self.lost += int(lost.sum())
        return messages.select(~lost)


def build(options: LossBurstOptions, context: Context) -> LossBurst | None:
    """The bursts of one run, or None with no interval."""
    return LossBurst(options, context) if options.intervals else None


EFFECT = EffectSpec(
    name="loss_burst",
    section="faults",
    stage=Stage.MESSAGE,
    options=LossBurstOptions,
    build=build,
    summary="every message of all or listed senders lost during stated intervals (bursts)",
    stream=5,
)
