"""A network channel between the two sites: which sample of the sender the receiver sees, when.

params   delay D >= 0 [s]: a packet stamped s arrives at s + D(s) + j, where
         D(s) = D + A sin(2 pi (s - t0) / T_v)  (time-varying delay: variation A in [0, D],
                period T_v; its rate |D'| <= 2 pi A / T_v must stay below 1), and
         j ~ U[0, J]  (jitter J >= 0, drawn per packet);
         reorder: false (default) keeps the channel FIFO: a packet never arrives before the one
                sent before it (its arrival is max(own, previous arrival)); true lets packets
                overtake, and the receiver discards a packet older than what it already has;
         loss: "bernoulli" loses each packet with probability `loss`; "gilbert-elliott" runs a
                two-state Markov chain per packet (good -> bad with ge_p_gb, bad -> good with
                ge_p_bg; it starts good) and loses a packet with ge_loss_good or ge_loss_bad;
         packet_period P >= 0: the sender sends a packet at the stamps t0 + n P only (P = 0:
                every sample it is given); between packets the receiver holds the last one;
         seed, stream: the draws come from random.Random(f"{seed}/{stream}"), three per packet
                in packet order (state, loss, jitter) whatever the settings, so a run is
                reproducible and channels with the same seed and stream see the same fates.
state    the packets in flight (stamp, arrival, values) and the newest delivered one
outputs  receive(t): the values of the newest sample (largest stamp) arrived by t; before any
         has arrived, the signal's value at the start time (that sample is not a packet and
         cannot be lost)

Without variation, jitter and loss this is y(t) = u(t - D). The orchestrator's connection
delays (orchestrator/links.py) and the Channel FMU both drive this class, so a channel gives
the same results whichever of them carries it.
"""
from __future__ import annotations

import math
import random
from collections import deque
from dataclasses import dataclass, field, fields

LOSS_MODELS = ("bernoulli", "gilbert-elliott")
# the random streams: one per direction between the sites (links of a direction share fates);
# named values, not free text, so that every FMI tool can set a Channel FMU's stream
STREAMS = ("", "forward", "backward")


class ChannelError(ValueError):
    """A channel parameter outside its range; the message names it and what is allowed."""


SEED_RANGE = (-2 ** 31, 2 ** 31 - 1)


def _param(default, unit: str, description: str):
    return field(default=default, metadata={"unit": unit, "description": description})


@dataclass(frozen=True)
class ChannelParams:
    delay: float = _param(0.0, "s", "one-way delay D: a packet stamped s arrives at s + D (+ variation, jitter)")
    variation: float = _param(0.0, "s", "amplitude A of the time-varying delay D + A sin(2 pi (s - t0) / T_v), <= D")
    variation_period: float = _param(1.0, "s", "period T_v of the delay variation (rate 2 pi A / T_v < 1)")
    jitter: float = _param(0.0, "s", "largest extra delay: each packet is late by a further j, uniform in [0, jitter]")
    reorder: bool = _param(False, "", "true: packets may overtake each other; false: first in, first out")
    loss: float = _param(0.0, "1", "loss probability of each packet with loss_model = bernoulli, in [0, 1)")
    loss_model: str = field(default="bernoulli", metadata={"unit": "", "description": "loss model",
                                                           "choices": ("LossModel", LOSS_MODELS)})
    ge_p_gb: float = _param(0.0, "1", "Gilbert-Elliott: probability per packet of going from the good to the bad state")
    ge_p_bg: float = _param(1.0, "1", "Gilbert-Elliott: probability per packet of going from the bad to the good state")
    ge_loss_good: float = _param(0.0, "1", "Gilbert-Elliott: loss probability in the good state")
    ge_loss_bad: float = _param(1.0, "1", "Gilbert-Elliott: loss probability in the bad state")
    packet_period: float = _param(0.0, "s", "the sender sends a packet every packet_period (0: every sample)")
    seed: int = _param(0, "", "seed of the random draws (jitter, loss)")
    stream: str = field(default="", metadata={"unit": "", "description": "random stream: same seed and stream, "
                                              "same fates", "choices": ("Stream", STREAMS)})

    def __post_init__(self):
        found = problems(self)
        if found:
            raise ChannelError(found[0])

    @property
    def is_constant(self) -> bool:
        """A plain constant delay: no variation, jitter, loss or packet period."""
        return (self.variation == 0 and self.jitter == 0 and self.packet_period == 0
                and mean_loss(self) == 0 and not (self.loss_model == "gilbert-elliott" and self.ge_p_gb > 0))


FIELDS = tuple(f.name for f in fields(ChannelParams))


def _finite(value, lo=0.0) -> bool:
    return not isinstance(value, bool) and isinstance(value, (int, float)) and math.isfinite(value) and value >= lo


def problems(p: ChannelParams) -> list[str]:
    """Every parameter outside its range, named with what is allowed."""
    out = []
    for name in ("delay", "variation", "jitter", "packet_period"):
        if not _finite(getattr(p, name)):
            out.append(f"{name} = {getattr(p, name)!r}: expected a finite number >= 0")
    if not (_finite(p.variation_period) and p.variation_period > 0):
        out.append(f"variation_period = {p.variation_period!r}: expected a finite number > 0")
    elif _finite(p.variation) and p.variation > 0 and 2 * math.pi * p.variation / p.variation_period >= 1:
        out.append(f"variation = {p.variation!r} with variation_period = {p.variation_period!r}: the delay would "
                   f"change faster than time (rate 2 pi A / T_v = {2 * math.pi * p.variation / p.variation_period:.3g}"
                   "); expected a rate < 1")
    if _finite(p.variation) and _finite(p.delay) and p.variation > p.delay:
        out.append(f"variation = {p.variation!r}: expected at most the delay {p.delay!r} (no negative delay)")
    if not (_finite(p.loss) and p.loss < 1.0):
        out.append(f"loss = {p.loss!r}: expected a probability in [0, 1)")
    for name in ("ge_p_gb", "ge_p_bg", "ge_loss_good", "ge_loss_bad"):
        if not (_finite(getattr(p, name)) and getattr(p, name) <= 1.0):
            out.append(f"{name} = {getattr(p, name)!r}: expected a probability in [0, 1]")
    if p.loss_model not in LOSS_MODELS:
        out.append(f"loss_model = {p.loss_model!r}: expected one of {', '.join(LOSS_MODELS)}")
    elif p.loss_model == "gilbert-elliott" and not out and p.ge_p_gb > 0 and p.ge_p_bg == 0 and p.ge_loss_bad >= 1:
        out.append("ge_p_bg = 0 with ge_loss_bad = 1: the channel would go silent for good; expected ge_p_bg > 0")
    elif p.loss_model == "gilbert-elliott" and not out and p.ge_loss_good >= 1 and (p.ge_p_gb == 0 or
                                                                                  p.ge_loss_bad >= 1):
        out.append(f"ge_loss_good = {p.ge_loss_good!r}: the channel would lose every packet in the good state it "
                   + ("never leaves" if p.ge_p_gb == 0 else "shares with a bad state that loses every packet too")
                   + "; expected ge_loss_good < 1")
    if isinstance(p.seed, bool) or not isinstance(p.seed, int):
        out.append(f"seed = {p.seed!r}: expected a whole number")
    elif not SEED_RANGE[0] <= p.seed <= SEED_RANGE[1]:
        # the Channel FMU's seed is an FMI Integer (32 bits): a larger one would wrap there
        out.append(f"seed = {p.seed!r}: expected a whole number in [{SEED_RANGE[0]}, {SEED_RANGE[1]}]")
    if not isinstance(p.reorder, bool):
        out.append(f"reorder = {p.reorder!r}: expected true or false")
    if p.stream not in STREAMS:
        out.append(f"stream = {p.stream!r}: expected one of {', '.join(map(repr, STREAMS))}")
    return out


def mean_loss(p: ChannelParams) -> float:
    """The long-run fraction of packets lost (Gilbert-Elliott: with the stationary state
    probabilities, bad = p_gb / (p_gb + p_bg))."""
    if p.loss_model == "bernoulli":
        return p.loss
    if p.ge_p_gb + p.ge_p_bg == 0:
        return p.ge_loss_good
    bad = p.ge_p_gb / (p.ge_p_gb + p.ge_p_bg)
    return (1 - bad) * p.ge_loss_good + bad * p.ge_loss_bad


class Fates:
    """Per packet, in order: (lost, extra delay from jitter)."""

    def __init__(self, p: ChannelParams):
        self.p = p
        self._rng = random.Random(f"{p.seed}/{p.stream}")
        self.bad = False

    def next(self) -> tuple[bool, float]:
        u_state, u_loss, u_jitter = self._rng.random(), self._rng.random(), self._rng.random()
        p = self.p
        if p.loss_model == "gilbert-elliott":
            self.bad = (u_state >= p.ge_p_bg) if self.bad else (u_state < p.ge_p_gb)
            lost = u_loss < (p.ge_loss_bad if self.bad else p.ge_loss_good)
        else:
            lost = u_loss < p.loss
        return lost, u_jitter * p.jitter


@dataclass
class _Packet:
    stamp: float
    arrival: float
    values: tuple


@dataclass
class Statistics:
    """What the channel did: packets sent and lost, and the delay (arrival - stamp) of the
    ones that arrived. With `packets` kept (a list), each packet's (stamp, delay or None if
    lost) too, so a summary can be taken over part of the run."""
    sent: int = 0
    lost: int = 0
    dropped_old: int = 0           # arrived after a newer packet (reorder = true): discarded
    delay_sum: float = 0.0
    delay_sq: float = 0.0
    delay_min: float = math.inf
    delay_max: float = 0.0
    packets: list | None = None

    def add(self, stamp: float, delay: float | None) -> None:
        self.sent += 1
        if self.packets is not None:
            self.packets.append((stamp, delay))
        if delay is None:
            self.lost += 1
            return
        self.delay_sum += delay
        self.delay_sq += delay * delay
        self.delay_min = min(self.delay_min, delay)
        self.delay_max = max(self.delay_max, delay)

    def summary(self, until: float | None = None) -> dict:
        """Counts and delay statistics (of the packets stamped up to `until`, if kept)."""
        if until is not None and self.packets is not None:
            part = Statistics()
            for stamp, delay in self.packets:
                if stamp <= until:
                    part.add(stamp, delay)
            part.dropped_old = self.dropped_old
            return part.summary()
        arrived = self.sent - self.lost
        mean = self.delay_sum / arrived if arrived else None
        return {"packets_sent": self.sent, "packets_lost": self.lost,
                "loss_rate": self.lost / self.sent if self.sent else None,
                "dropped_out_of_order": self.dropped_old, "delay_mean_s": mean,
                "delay_std_s": math.sqrt(max(self.delay_sq / arrived - mean * mean, 0.0)) if arrived else None,
                "delay_min_s": self.delay_min if arrived else None, "delay_max_s": self.delay_max if arrived else None}


class DelayLine:
    """The channel's state and its two operations, `send` and `receive` (times in seconds).

    `tolerance` is how close two times must be to count as equal (float times from a step
    counter); callers pass a small fraction of their step. `keep_packets` keeps every
    packet's stamp and delay in `stats.packets` (for statistics over part of a run).
    """

    def __init__(self, params: ChannelParams, start_time: float, initial: tuple, tolerance: float = 0.0,
                 keep_packets: bool = False):
        self.params = params
        self.start_time = start_time
        self.tolerance = tolerance
        self._fates = Fates(params)
        self._delivered = _Packet(-math.inf, -math.inf, tuple(initial))
        self._in_flight: deque[_Packet] = deque()   # sorted by stamp
        self._last_arrival = -math.inf
        self._last_stamp = -math.inf
        self.stats = Statistics(packets=[] if keep_packets else None)

    @property
    def lanes(self) -> int:
        return len(self._delivered.values)

    def delay_at(self, stamp: float) -> float:
        """D(s): the delay before jitter of a packet stamped s."""
        p = self.params
        if p.variation == 0:
            return p.delay
        return p.delay + p.variation * math.sin(2 * math.pi * (stamp - self.start_time) / p.variation_period)

    def _is_packet_time(self, stamp: float) -> bool:
        period = self.params.packet_period
        if period == 0:
            return True
        n = (stamp - self.start_time) / period
        return abs(n - round(n)) * period <= self.tolerance

    def send(self, stamp: float, values: tuple) -> None:
        """A sample of the sender's signals at time `stamp` (stamps never decrease).

        A sample stamped at the start time redefines the signal's value before the start (what
        the receiver sees until the first packet arrives); it is not a packet and cannot be
        lost. A later sample with the same stamp as the last one replaces it in its packet.
        Samples between packet times (packet_period > 0) are not sent.
        """
        if len(values) != self.lanes:
            raise ValueError(f"a sample of {len(values)} values for a channel of {self.lanes} lanes")
        values = tuple(values)
        if stamp <= self.start_time + self.tolerance:
            self._delivered = _Packet(-math.inf, -math.inf, values)
            return
        if stamp < self._last_stamp - self.tolerance:
            raise ValueError(f"sample stamped {stamp!r} s after one stamped {self._last_stamp!r} s: "
                             "expected non-decreasing stamps")
        if abs(stamp - self._last_stamp) <= self.tolerance:
            # the same packet again: new values, same fate
            for packet in self._in_flight:
                if abs(packet.stamp - stamp) <= self.tolerance:
                    packet.values = values
            return
        if not self._is_packet_time(stamp):
            return
        self._last_stamp = stamp
        lost, late = self._fates.next()
        if lost:
            self.stats.add(stamp, None)
            return
        arrival = stamp + self.delay_at(stamp) + late
        if not self.params.reorder:
            arrival = max(arrival, self._last_arrival)
        self._last_arrival = max(self._last_arrival, arrival)
        self.stats.add(stamp, arrival - stamp)
        self._in_flight.append(_Packet(stamp, arrival, values))

    def receive(self, time: float) -> tuple:
        """The values of the newest sample arrived by `time` (times never decrease)."""
        horizon = time + self.tolerance
        waiting = []
        queue = self._in_flight
        earliest = self.params.delay - self.params.variation   # no packet arrives sooner after its stamp
        while queue and queue[0].stamp + earliest <= horizon:
            packet = queue.popleft()
            if packet.arrival <= horizon:
                if packet.stamp > self._delivered.stamp:
                    self._delivered = packet
                else:
                    self.stats.dropped_old += 1
            else:
                waiting.append(packet)          # held up by jitter or variation
        newest = self._delivered.stamp
        stale = [p for p in waiting if p.stamp <= newest]
        self.stats.dropped_old += len(stale)
        queue.extendleft(reversed([p for p in waiting if p.stamp > newest]))
        return self._delivered.values
