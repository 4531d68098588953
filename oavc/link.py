"""Neighbours over a link: stamped broadcasts, latency, jitter, loss, and each agent's view.

Numpy, and one compiled pass (numba) applying a delivered batch. Every agent broadcasts its own on-board position estimate at ``rate``; each copy to
each other agent is lost with probability ``loss`` and otherwise arrives ``latency + U(0, jitter)``
seconds after it was sent. Agent i's view of agent j is the newest (by send stamp) copy i has
received; the fault stage ``message`` sees every batch before it is delivered.

The margin (:mod:`oavc.margin`) assumes at most ``max_lost`` consecutive lost copies per
sender-receiver pair, so the information is never older than :attr:`LinkModel.age_bound`
``= latency + jitter + (max_lost + 1) / rate``; an agent whose view breaks that bound holds its
previous plan (the loop counts it as ``stale_holds``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numba import njit

__all__ = ["RADIO", "Link", "LinkModel", "Messages", "distinct_columns", "view_conflicts"]

#: The "radio" preset (Crazyflie-class 2.4 GHz P2P broadcast; values and sources:
#: scenarios/README.md "Communication presets").
RADIO = {"latency": 0.01, "jitter": 0.01, "loss": 0.1, "rate": 50.0, "max_lost": 3}


@dataclass(frozen=True)
class LinkModel:
    """The link's parameters.

    Attributes
    ----------
    model : str
        ``"ideal"`` (every agent sees every neighbour's current estimate), ``"radio"`` or
        ``"custom"``.
    latency : float
        Fixed part of the delivery delay, s.
    jitter : float
        The delay's random part is uniform in ``[0, jitter]``, s.
    loss : float
        Probability that one copy (one sender to one receiver) is lost, in [0, 1).
    rate : float
        Broadcast rate, Hz.
    max_lost : int
        Longest run of lost copies the margin assumes.
    """

    model: str = "ideal"
    latency: float = 0.0
    jitter: float = 0.0
    loss: float = 0.0
    rate: float = 0.0
    max_lost: int = 0

    @property
    def ideal(self) -> bool:
        """True for the ideal link (no messages: views are the current estimates)."""
        return self.model == "ideal"

    @property
    def age_bound(self) -> float:
        """A, the oldest a neighbour's information may be at a planner tick, s (0 if ideal)."""
        if self.ideal:
            return 0.0
        return self.latency + self.jitter + (self.max_lost + 1) / self.rate

    @classmethod
    def from_config(cls, config) -> LinkModel:
        """The model of a ``[communication]`` table (``oavc.scenario.CommunicationConfig``)."""
        if config.model == "ideal":
            return cls()
        values = dict(RADIO)
        if config.model == "custom":
            values = {key: getattr(config, key) for key in RADIO}
        return cls(model=config.model, **values)


@dataclass
class Messages:
    """One batch of delivered copies (what the ``message`` fault stage sees and returns).

    Attributes
    ----------
    sender, receiver : np.ndarray
        Agent indices, shape (k,).
    position : np.ndarray
        The sender's position estimate when it sent the copy, m, shape (k, 2).
    velocity : np.ndarray
        The sender's velocity estimate when it sent the copy, m/s, shape (k, 2).
    sent : np.ndarray
        Send stamps, s, shape (k,).
    """

    sender: np.ndarray
    receiver: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    sent: np.ndarray

    def select(self, keep: np.ndarray) -> Messages:
        """The copies where ``keep`` (bool mask or indices)."""
        return Messages(
            self.sender[keep],
            self.receiver[keep],
            self.position[keep],
            self.velocity[keep],
            self.sent[keep],
        )

    def __len__(self) -> int:
        return len(self.sent)


@dataclass
class _Chunk:
    """The copies of one broadcast still in flight (:class:`Link`)."""

    t: float  # send stamp, s
    positions: np.ndarray  # the senders' position estimates, m, (n, 2)
    velocities: np.ndarray  # the senders' velocity estimates, m/s, (n, 2)
    pairs: np.ndarray  # each copy's sender-receiver pair (index into the pair tables), (k,)
    arrival: np.ndarray  # each copy's arrival time, s, (k,)


class Link:
    """The copies in flight and every agent's view of its neighbours.

    Parameters
    ----------
    model : LinkModel
        A non-ideal model.
    start : np.ndarray
        Positions at t = 0, m, shape (n, 2): every view starts from them, stamped 0.
    rng : numpy.random.Generator
        The ``"link"`` stream (loss and delay draws).
    on_delivery : callable, optional
        ``(t, Messages) -> Messages``, the fault stage applied to each delivered batch.
    """

    def __init__(
        self,
        model: LinkModel,
        start: np.ndarray,
        rng: np.random.Generator,
        on_delivery: Callable[[float, Messages], Messages] | None = None,
    ):
        if model.ideal:
            raise ValueError("the ideal link has no messages")
        start = np.asarray(start, dtype=float)
        n = len(start)
        self.model = model
        self.n = n
        self.rng = rng
        self.on_delivery = on_delivery
        self.views = np.broadcast_to(start, (n, n, 2)).copy()  # views[i, j]: i's view of j
        self.velocities = np.zeros((n, n, 2))  # the velocity j sent with views[i, j], m/s
        self.stamps = np.zeros((n, n))  # send time of views[i, j], s
        others = ~np.eye(n, dtype=bool)
        self._receiver, self._sender = np.nonzero(others)
        # the loss and delay draws of one broadcast, filled in place (``Generator.random(out=)``
        # gives the values of ``random(k)``): no fresh arrays of n (n - 1) draws per broadcast
        self._lottery, self._spread = np.empty(len(self._sender)), np.empty(len(self._sender))
        # the copies in flight, one chunk per broadcast, oldest first: a broadcast appends its
        # chunk instead of re-concatenating everything pending, and the due copies are taken in
        # the same order as from one concatenated queue. A chunk keeps the broadcast's stamp and
        # estimates and, per kept copy, its pair (index into _sender/_receiver) and arrival time:
        # the copies' Messages are made only for the fault stage
        self._chunks: list[_Chunk] = []
        self.sent = 0
        self.lost = 0
        self.delivered = 0

    def broadcast(
        self, t: float, positions: np.ndarray, velocities: np.ndarray | None = None
    ) -> None:
        """Every agent sends its own estimates ``positions[j]`` (m) and ``velocities[j]`` (m/s,
        zero when None), shape (n, 2), stamped t."""
        m = self.model
        k = len(self._sender)
        velocities = np.zeros((self.n, 2)) if velocities is None else np.asarray(velocities, float)
        lottery, spread = self._lottery, self._spread
        self.rng.random(out=lottery)  # the loss draws, then the delay draws
        self.rng.random(out=spread)
        positions = np.array(positions, dtype=float)  # a copy: the chunk keeps it
        velocities = np.array(velocities, dtype=float)
        if positions.shape != (self.n, 2) or velocities.shape != (self.n, 2):
            raise ValueError(f"positions and velocities must have shape ({self.n}, 2)")
        pairs, arrival = _kept_pairs(
            lottery, spread, float(m.loss), float(m.latency), float(m.jitter), float(t)
        )
        self.sent += k
        self.lost += k - len(pairs)
        if len(pairs):
            self._chunks.append(_Chunk(float(t), positions, velocities, pairs, arrival))

    def broadcast_numpy(
        self, t: float, positions: np.ndarray, velocities: np.ndarray | None = None
    ) -> None:
        """The numpy formulation of :meth:`broadcast` (the reference its tests compare with)."""
        m = self.model
        k = len(self._sender)
        velocities = np.zeros((self.n, 2)) if velocities is None else np.asarray(velocities, float)
        kept = self.rng.random(k) >= m.loss
        delay = m.latency + m.jitter * self.rng.random(k)
        self.sent += k
        self.lost += int(k - kept.sum())
        pairs = np.flatnonzero(kept)
        if pairs.size:
            chunk = _Chunk(
                float(t), np.array(positions, float), np.array(velocities, float), pairs,
                t + delay[kept],
            )  # fmt: skip
            self._chunks.append(chunk)

    def pending(self) -> list[tuple[Messages, np.ndarray]]:
        """The copies in flight, one (Messages, arrival times in s) pair per broadcast, in queue
        order."""
        return [(self._messages(c, c.pairs), c.arrival) for c in self._chunks]

    @property
    def _arrival(self) -> np.ndarray:
        """Arrival times of the copies in flight, s, in queue order, shape (k,)."""
        if not self._chunks:
            return np.zeros(0)
        return np.concatenate([c.arrival for c in self._chunks])

    def _messages(self, chunk: _Chunk, pairs: np.ndarray) -> Messages:
        """The copies ``pairs`` (indices into the pair tables) of ``chunk``'s broadcast."""
        sender = self._sender[pairs]
        return Messages(
            sender,
            self._receiver[pairs],
            chunk.positions[sender],
            chunk.velocities[sender],
            np.full(len(pairs), chunk.t),
        )

    def deliver(self, t: float) -> None:
        """Hand over every copy due by time t (after the fault stage); newest stamp wins."""
        limit = t + 1e-9
        if self.on_delivery is None:  # chunk after chunk in queue order: as one batch
            rest = []
            for c in self._chunks:
                left, taken = _deliver_due(
                    c.pairs, c.arrival, limit, c.positions, c.velocities, c.t, self.views,
                    self.velocities, self.stamps,
                )  # fmt: skip
                self.delivered += taken
                if left:
                    c.pairs, c.arrival = c.pairs[:left], c.arrival[:left]
                    rest.append(c)
            self._chunks = rest
            return
        parts, rest = [], []
        for c in self._chunks:
            due = c.arrival <= limit
            if due.all():
                parts.append(self._messages(c, c.pairs))
            elif due.any():
                parts.append(self._messages(c, c.pairs[due]))
                c.pairs, c.arrival = c.pairs[~due], c.arrival[~due]
                rest.append(c)
            else:
                rest.append(c)
        if not parts:
            return
        self._chunks = rest
        batch = parts[0] if len(parts) == 1 else _concatenated(parts)
        self._take(self.on_delivery(t, batch))

    def _take(self, batch: Messages) -> None:
        """Count and apply one delivered batch."""
        if not len(batch):
            return
        self.delivered += len(batch)
        if not self._apply_compiled(batch):
            self._apply(batch)

    def _apply_compiled(self, batch: Messages) -> bool:
        """:meth:`_apply` in one compiled pass over the batch in its order (a copy replaces the
        view when its stamp is at least the view's: per pair the last copy of the newest stamp
        wins, as after the sort); False (nothing applied) for a batch it does not take: indices
        that are not int64 within 0..n-1, non-float64 arrays, a NaN stamp."""
        receiver, sender = batch.receiver, batch.sender
        position, velocity, sent = batch.position, batch.velocity, batch.sent
        k = len(sent)
        arrays = (receiver, sender, position, velocity, sent)
        if not all(isinstance(a, np.ndarray) for a in arrays) or not (
            receiver.dtype == sender.dtype == np.int64
            and position.dtype == velocity.dtype == sent.dtype == np.float64
            and receiver.shape == sender.shape == (k,)
            and position.shape == velocity.shape == (k, 2)
        ):
            return False
        return _apply_newest(
            *(np.ascontiguousarray(a) for a in arrays), self.views, self.velocities, self.stamps
        )

    def _apply(self, batch: Messages) -> None:
        """Apply a delivered batch (numpy; the reference of :meth:`_apply_compiled`)."""
        key = batch.receiver * self.n + batch.sender
        order = np.lexsort((batch.sent, key))
        key = key[order]
        last = np.append(key[1:] != key[:-1], True)  # newest copy of each pair
        pick = order[last]
        i, j = batch.receiver[pick], batch.sender[pick]
        newer = batch.sent[pick] >= self.stamps[i, j]  # the start views are stamped 0
        i, j, pick = i[newer], j[newer], pick[newer]
        self.views[i, j] = batch.position[pick]
        self.velocities[i, j] = batch.velocity[pick]
        self.stamps[i, j] = batch.sent[pick]

    def predicted(self, t: float, horizon: float | None = None) -> np.ndarray:
        """Every view moved on by dead reckoning to time t, m, shape (n, n, 2).

        ``views[i, j] + velocities[i, j] min(t - stamps[i, j], horizon)``: where j is now if it
        kept the velocity it sent (for at most ``horizon`` s; None: however old). Its error is
        at most ``eps_v tau + a_max tau^2 / 2`` for information ``tau`` old (eps_v: j's
        velocity-estimate error, a_max: its acceleration bound), below the ``v_max tau`` the
        margin allows whenever ``tau <= 2 (v_max - eps_v) / a_max``. Information older than
        the horizon (the margin's age bound A) is moved on by A only: its error is at most the
        error at A plus j's own travel since, ``<= v_max tau`` again (an unbounded extrapolation
        of an old velocity could be off by ``2 v_max tau``).
        """
        return _dead_reckoned(
            self.views, self.velocities, self.stamps, float(t),
            math.inf if horizon is None else float(horizon),
        )  # fmt: skip

    def extra_shift(self, t: float, max_speed: float) -> np.ndarray:
        """The bisector shift that information older than the age bound A needs, m, (n, n).

        ``v_max max(0, tau - A) / 2`` for agent i's information on j ``tau`` old: the margin's
        communication term covers ``v_max (A + T)`` of a neighbour's travel, shared by the two
        sides of the bisector; each second beyond A adds ``v_max`` of travel, half of it on
        i's side (README "Safety argument under imperfect knowledge").
        """
        excess = np.maximum(t - self.stamps - self.model.age_bound, 0.0)
        np.fill_diagonal(excess, 0.0)
        return 0.5 * max_speed * excess

    def ages(self, t: float, i: int) -> np.ndarray:
        """How old agent i's information on each other agent is at time t, s, shape (n - 1,)."""
        return t - np.delete(self.stamps[i], i)

    def stale(self, t: float, agents) -> np.ndarray:
        """Per agent of ``agents`` (indices, shape (k,)): is some neighbour's information older
        than the margin's age bound? Shape (k,), bool."""
        agents = np.atleast_1d(np.asarray(agents, dtype=np.intp))
        if agents.size and not (agents.min() >= -self.n and agents.max() < self.n):
            raise IndexError(f"agents must be indices of the {self.n} agents")
        return _stale_rows(self.stamps, agents % self.n, float(t), self.model.age_bound + 1e-9)


@njit(cache=True)
def _dead_reckoned(
    views, velocities, stamps, t, horizon
):  # pragma: no cover - compiled; tested against the numpy formulation
    """:meth:`Link.predicted`: ``views + velocities * min(t - stamps, horizon)`` in one pass
    (a NaN age stays NaN, as with ``np.minimum``)."""
    n, m = stamps.shape
    out = np.empty((n, m, 2))
    for i in range(n):
        for j in range(m):
            age = t - stamps[i, j]
            if age > horizon or horizon != horizon:
                age = horizon
            out[i, j, 0] = views[i, j, 0] + velocities[i, j, 0] * age
            out[i, j, 1] = views[i, j, 1] + velocities[i, j, 1] * age
    return out


@njit(cache=True)
def _stale_rows(
    stamps, agents, t, bound
):  # pragma: no cover - compiled; tested against the numpy formulation
    """:meth:`Link.stale`: per agent of ``agents`` (indices in 0..n-1), is the largest age
    ``t - stamps[i, k]`` over its neighbours k (its own entry 0, at least 0) above ``bound``;
    False where an age is NaN (``np.max`` propagates it and NaN > bound is False)."""
    out = np.zeros(agents.size, np.bool_)
    for r in range(agents.size):
        i = agents[r]
        oldest, nan = 0.0, False
        for k in range(stamps.shape[1]):
            if k != i:
                age = t - stamps[i, k]
                if age != age:
                    nan = True
                elif age > oldest:
                    oldest = age
        out[r] = oldest > bound and not nan
    return out


def _concatenated(parts: list[Messages]) -> Messages:
    """The batches ``parts`` as one, in order."""
    return Messages(
        np.concatenate([p.sender for p in parts]),
        np.concatenate([p.receiver for p in parts]),
        np.concatenate([p.position for p in parts]),
        np.concatenate([p.velocity for p in parts]),
        np.concatenate([p.sent for p in parts]),
    )


@njit(cache=True)
def _apply_newest(
    receiver, sender, position, velocity, sent, views, velocities, stamps
):  # pragma: no cover - compiled; tested against Link._apply
    """:meth:`Link._apply_compiled`: False, nothing written, for a NaN stamp or an index out of
    range; else every copy in order replaces the view whose stamp it reaches."""
    n = stamps.shape[0]
    for k in range(sent.size):
        if math.isnan(sent[k]) or not (0 <= receiver[k] < n and 0 <= sender[k] < n):
            return False
    for k in range(sent.size):
        i, j = receiver[k], sender[k]
        if sent[k] >= stamps[i, j]:
            views[i, j, 0], views[i, j, 1] = position[k, 0], position[k, 1]
            velocities[i, j, 0], velocities[i, j, 1] = velocity[k, 0], velocity[k, 1]
            stamps[i, j] = sent[k]
    return True


@njit(cache=True)
def _kept_pairs(
    lottery, spread, loss, latency, jitter, t
):  # pragma: no cover - compiled; tested against Link.broadcast_numpy
    """The copies of one broadcast that are not lost (``lottery >= loss``), in pair order: the
    pair index and arrival ``t + latency + jitter * spread`` of each (:meth:`Link.broadcast`)."""
    count = 0
    for k in range(lottery.size):
        if lottery[k] >= loss:
            count += 1
    pairs, arrival = np.empty(count, np.int64), np.empty(count)
    c = 0
    for k in range(lottery.size):
        if lottery[k] >= loss:
            pairs[c] = k
            delay = latency + jitter * spread[k]
            arrival[c] = t + delay
            c += 1
    return pairs, arrival


@njit(cache=True)
def _deliver_due(
    pairs, arrival, limit, positions, velocities, t, views, vel, stamps
):  # pragma: no cover - compiled; tested against the fault-stage path of Link.deliver
    """Apply the copies of one chunk due by ``limit`` in order (a copy replaces the view when
    its stamp ``t`` is at least the view's, as :func:`_apply_newest`) and move the others, in
    order, to the front of ``pairs`` and ``arrival``: (how many are left, how many taken).

    ``pairs`` ascending, indices into the pair tables of :class:`Link` (``np.nonzero`` of the
    off-diagonal: pair ``p = i (n - 1) + r`` is receiver i, sender ``r + (r >= i)``); the
    receiver is followed along the ascending pairs instead of read from a table."""
    n = stamps.shape[0]
    i, base, left = 0, 0, 0
    for k in range(pairs.size):
        p = pairs[k]
        if arrival[k] <= limit:
            while p >= base + n - 1:
                i += 1
                base += n - 1
            j = p - base
            if j >= i:
                j += 1
            if t >= stamps[i, j]:
                views[i, j, 0], views[i, j, 1] = positions[j, 0], positions[j, 1]
                vel[i, j, 0], vel[i, j, 1] = velocities[j, 0], velocities[j, 1]
                stamps[i, j] = t
        else:
            pairs[left], arrival[left] = p, arrival[k]
            left += 1
    return left, pairs.size - left


def distinct_columns(views: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The distinct points of each column of ``views`` (n, m, 2) and where each view is in them.

    Returns ``points`` (u, 2) and ``inverse`` (n, m) with ``views == points[inverse]`` bit for
    bit: a function of one point applied to ``points`` and gathered by ``inverse`` gives its
    values on every view, computed once per distinct point. The views of one sender are mostly
    the same few broadcasts (every receiver got the same copies), so ``u`` is a small multiple
    of m. Points are compared by their bits (-0.0 and 0.0 apart, equal NaNs together); a column
    is searched among its first ``DISTINCT_SLOTS`` distinct points only (beyond them a point is
    kept again, not looked for).
    """
    array = np.ascontiguousarray(views, dtype=np.float64)
    if array.ndim != 3 or array.shape[2] != 2:
        raise ValueError(f"views must have shape (n, m, 2), got {array.shape}")
    return _distinct_columns(array, array.view(np.int64), DISTINCT_SLOTS)


DISTINCT_SLOTS = 8  # distinct points per column searched by distinct_columns


@njit(cache=True)
def _distinct_columns(
    views, bits, slots
):  # pragma: no cover - compiled; tested against the views it reproduces
    """:func:`distinct_columns` (``bits``: ``views`` as int64)."""
    n, m = views.shape[0], views.shape[1]
    points = np.empty((n * m, 2))
    keys = np.empty((n * m, 2), np.int64)
    inverse = np.empty((n, m), np.int64)
    seen = np.empty(slots, np.int64)
    u = 0
    for j in range(m):
        count = 0
        for i in range(n):
            bx, by = bits[i, j, 0], bits[i, j, 1]
            found = -1
            for s in range(count):
                q = seen[s]
                if keys[q, 0] == bx and keys[q, 1] == by:
                    found = q
                    break
            if found < 0:
                points[u, 0], points[u, 1] = views[i, j, 0], views[i, j, 1]
                keys[u, 0], keys[u, 1] = bx, by
                found = u
                u += 1
                if count < slots:
                    seen[count] = found
                    count += 1
            inverse[i, j] = found
    return points[:u].copy(), inverse


def view_conflicts(views: np.ndarray, agents: np.ndarray, limit: float) -> int:
    """How many of ``agents`` see a neighbour nearer than ``limit`` (m) in their own view.

    ``views`` (n, n, 2): ``views[i, k]`` where agent i places agent k, ``views[i, i]`` itself
    (m); ``agents`` indices (k,). One compiled pass; the distances are ``math.hypot``, as
    ``np.hypot`` (a NaN distance is never a conflict, as with ``np.min``).
    """
    return int(
        _count_conflicts(
            np.ascontiguousarray(views, dtype=float),
            np.ascontiguousarray(agents, dtype=np.intp),
            float(limit),
        )
    )


@njit(cache=True)
def _count_conflicts(views, agents, limit):  # pragma: no cover - compiled; tested vs numpy
    """Per agent: no neighbour's ``math.hypot`` distance NaN and one below ``limit``. The hypot
    is taken only where the squared distance is NaN or within a loose bound of ``limit**2``
    (every other distance is farther than ``limit``): the same count, without a hypot per
    pair."""
    count = 0
    loose = (limit * (1.0 + 1e-6)) ** 2 if limit > 0.0 else 0.0
    for r in range(agents.size):
        i = agents[r]
        ox, oy = views[i, i, 0], views[i, i, 1]
        near, nan = False, False
        for k in range(views.shape[1]):
            if k != i:
                dx, dy = views[i, k, 0] - ox, views[i, k, 1] - oy
                if not dx * dx + dy * dy > loose:  # NaN and overflow to inf (limit inf) too
                    gap = math.hypot(dx, dy)
                    if gap != gap:  # a NaN distance: no conflict (np.min propagates it)
                        nan = True
                        break
                    near = near or gap < limit
        if near and not nan:
            count += 1
    return count
