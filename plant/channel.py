"""Communication channel between the two sites: a delay line for samples of several signals.

state    the samples in flight (time stamp, arrival time, values) and the values delivered last
inputs   samples: values of the sender's signals with the time they belong to (their stamp)
outputs  at time t, the values of the newest sample (largest stamp) that has arrived by t;
         before any sample arrives, the signal's value at the start time
params   delay D [s] >= 0, jitter J [s] >= 0, loss probability p in [0, 1), seed

A sample stamped s arrives at s + D + j, with j drawn uniformly from [0, J]; with probability p
it never arrives. Without jitter and loss the output is y(t) = u(t - D) for the sampled
signal u (held between samples), and u(t) = u(t0) for t < t0 + D.  All the samples of one call
travel together (one packet), so loss and jitter hit every signal of the packet alike. A sample
overtaken by a newer one (jitter can reorder) is discarded on arrival: the receiver keeps the
newest data, as a networked controller does.

Random draws come from `random.Random(seed)`, two per packet (loss, then jitter) whether or
not loss or jitter is on, so a run is reproducible from its seed.
"""
from __future__ import annotations

import math
import random
from collections import deque
from dataclasses import dataclass, field

from plant.params import ParameterError, check_ranges, param


@dataclass(frozen=True)
class ChannelParams:
    delay: float = param(0.0, "s", "fixed one-way delay D: a sample stamped s arrives at s + D (+ jitter)",
                         "nonnegative")
    jitter: float = param(0.0, "s", "largest extra delay: each packet is late by a further j, uniform in [0, jitter]",
                          "nonnegative")
    loss: float = param(0.0, "1", "probability that a packet is lost, in [0, 1)", "nonnegative")
    seed: int = field(default=0, metadata={"description": "seed of the random draws for jitter and loss"})

    def __post_init__(self):
        check_ranges(self)
        if not self.loss < 1.0:
            raise ParameterError(f"loss = {self.loss!r}: expected a probability in [0, 1)")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            raise ParameterError(f"seed = {self.seed!r}: expected a whole number")


@dataclass
class _Packet:
    stamp: float
    arrival: float
    values: tuple[float, ...]


class DelayLine:
    """The channel's state and its two operations, `send` and `receive` (times in seconds).

    `tolerance` is how close two times must be to count as equal (float times from a step
    counter); callers pass a small fraction of their step.
    """

    def __init__(self, params: ChannelParams, start_time: float, initial: tuple[float, ...], tolerance: float = 0.0):
        self.params = params
        self.start_time = start_time
        self.tolerance = tolerance
        self._rng = random.Random(params.seed)
        self._delivered = _Packet(-math.inf, -math.inf, tuple(initial))
        self._in_flight: deque[_Packet] = deque()   # sorted by stamp

    @property
    def lanes(self) -> int:
        return len(self._delivered.values)

    def send(self, stamp: float, values: tuple[float, ...]) -> None:
        """A sample of the sender's signals at time `stamp` (stamps never decrease).

        A sample stamped at the start time redefines the signal's value before the start (what
        the receiver sees until the first packet arrives); it is not a packet and cannot be
        lost. A later sample with the same stamp as the last one replaces it.
        """
        if len(values) != self.lanes:
            raise ValueError(f"a sample of {len(values)} values for a channel of {self.lanes} lanes")
        values = tuple(values)
        if stamp <= self.start_time + self.tolerance:
            self._delivered = _Packet(-math.inf, -math.inf, values)
            return
        if self._in_flight and stamp < self._in_flight[-1].stamp - self.tolerance:
            raise ValueError(f"sample stamped {stamp!r} s after one stamped {self._in_flight[-1].stamp!r} s: "
                             "expected non-decreasing stamps")
        lost = self._rng.random() < self.params.loss
        late = self._rng.random() * self.params.jitter
        if self._in_flight and abs(stamp - self._in_flight[-1].stamp) <= self.tolerance:
            self._in_flight.pop()
        if not lost:
            self._in_flight.append(_Packet(stamp, stamp + self.params.delay + late, values))

    def receive(self, time: float) -> tuple[float, ...]:
        """The values of the newest sample arrived by `time` (times never decrease)."""
        horizon = time + self.tolerance
        waiting = []
        queue = self._in_flight
        # packets are sorted by stamp and none arrives before stamp + delay: stop at the first
        # that cannot have arrived yet
        while queue and queue[0].stamp + self.params.delay <= horizon:
            packet = queue.popleft()
            if packet.arrival <= horizon:
                if packet.stamp > self._delivered.stamp:
                    self._delivered = packet
            else:
                waiting.append(packet)          # held up by jitter
        newest = self._delivered.stamp
        queue.extendleft(reversed([p for p in waiting if p.stamp > newest]))
        return self._delivered.values
