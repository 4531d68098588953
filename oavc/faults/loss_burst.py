"""Message loss bursts: stated intervals of silence, or Gilbert-Elliott bursts (stage message).

Every copy that a listed agent (all agents when ``agents`` is absent) broadcasts at a time inside
one of the ``intervals`` ``[start, end)`` (s, by its send stamp) is lost, on top of the link's own
independent losses (:mod:`oavc.link`): a jammed channel, a drone behind a wall. The receivers'
information on those senders ages through the burst; once it is older than the margin's age
bound (``LinkModel.age_bound``, i.e. a burst longer than ``max_lost`` broadcasts) the receiver
holds its previous cell and plan (the loop's ``stale_holds``) until fresh copies arrive, so the
communication margin never has to cover an age it was not derived for.

Random bursts (``burst_enter`` > 0): a Gilbert-Elliott channel per sender-receiver pair, two
states, good and bad; at every copy of the pair that reaches this stage the channel moves from good
to bad with ``burst_enter`` and from bad to good with ``burst_leave``, and a copy is lost while it
is bad. Bursts are then ``1 / burst_leave`` copies long on average and the long-run share of lost
copies is ``burst_enter / (burst_enter + burst_leave)``. The chain steps once per copy that the
link's own losses let through (in send order within a pair), from the good state, on the effect's
random stream; the listed agents are the senders whose pairs have such a channel.
"""

from __future__ import annotations

import numpy as np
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
    burst_enter: float = Field(
        0.0,
        ge=0.0,
        le=1.0,
        description="Gilbert-Elliott: chance per copy that a pair's channel turns bad, 1 (0: off)",
    )
    burst_leave: float = Field(
        0.5,
        gt=0.0,
        le=1.0,
        description="Gilbert-Elliott: chance per copy that a bad channel recovers, 1",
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
        self.enter, self.leave = float(options.burst_enter), float(options.burst_leave)
        self.n = int(context.n_drones)
        self.rng = context.generator() if self.enter > 0 else None
        self.bad = np.zeros(self.n * self.n, dtype=bool)  # channel state by receiver * n + sender

    def __call__(self, t: float, messages: Messages) -> Messages:
        """The batch without the copies sent inside a burst by a silenced sender."""
        lost = in_intervals(self.intervals, messages.sent) & self.affected[messages.sender]
        if self.rng is not None and len(messages):
            lost |= self._channel(messages) & self.affected[messages.sender]
        if not lost.any():
            return messages
        self.lost += int(lost.sum())
        return messages.select(~lost)

    def _channel(self, messages: Messages) -> np.ndarray:
        """Step each pair's Gilbert-Elliott channel once per copy; True where it is bad."""
        key = messages.receiver * self.n + messages.sender
        order = np.lexsort((messages.sent, key))  # by pair, then send time
        ordered = key[order]
        first = np.r_[True, ordered[1:] != ordered[:-1]]
        index = np.arange(len(order))
        rank = index - np.maximum.accumulate(np.where(first, index, 0))  # copy number in pair
        bad = np.zeros(len(key), dtype=bool)
        for r in range(int(rank.max()) + 1):
            copies = order[rank == r]
            pairs = key[copies]
            draw = self.rng.random(len(copies))
            state = np.where(self.bad[pairs], draw >= self.leave, draw < self.enter)
            self.bad[pairs] = state
            bad[copies] = state
        return bad


def build(options: LossBurstOptions, context: Context) -> LossBurst | None:
    """The bursts of one run, or None with neither an interval nor random bursts."""
    return LossBurst(options, context) if options.intervals or options.burst_enter > 0 else None


EFFECT = EffectSpec(
    name="loss_burst",
    section="faults",
    stage=Stage.MESSAGE,
    options=LossBurstOptions,
    build=build,
    summary="messages of all or listed senders lost in stated intervals or Gilbert-Elliott bursts",
    stream=5,
)
