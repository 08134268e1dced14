"""The master algorithm (orchestrator/master.py) against the contract in its module docstring,
with fake components only (tests/fakes.py).

Notation: H base step, t_k = T0 + k H, "row j" the outputs published at t_j (row 0 is what
`initialize` returns, row j >= 1 what `observe` sees after round j - 1). A Source publishes
f(j) at t_j; f is injective, so every received value tells which sample it is.
"""
from __future__ import annotations

import numpy as np
import pytest

from fakes import Constant, Integrator, PassThrough, Sink, Source
from orchestrator.master import Link, MasterAlgorithm, Outcome

H = 0.5          # a power of two: T0 + k H is exact, so times can be compared with ==
T0 = 2.0
STOP = 100.0
COUPLINGS = ("jacobi", "gauss-seidel")


def f(j: int) -> float:
    return 100.0 + j


def simulate(components, links, rounds, coupling, rates=None, step=H, t0=T0, log=None, stop_when=None):
    """Initialize and run; returns (master, outcome, rows) with rows[j] the row published at t_j."""
    master = MasterAlgorithm(components, links, rates or {}, coupling, step, t0)
    rows = [master.initialize(STOP).copy()]

    def observe(k, t, row):
        rows.append(row.copy())
        if log is not None:
            log.append(("observe", k, t))
        return stop_when is not None and stop_when(k)

    outcome = master.run(rounds, observe)
    return master, outcome, np.array(rows)


def column(master, rows, name):
    return rows[:, master.names.index(name)]


def round_of_each_step(log, name):
    """For every do_step of `name` in a shared log, the round it happened in (rounds observed before it)."""
    rounds, done = [], 0
    for entry in log:
        if entry[0] == "observe":
            done += 1
        elif entry[0] == name and entry[1] == "do_step":
            rounds.append(done)
    return rounds


# -- delay lines --------------------------------------------------------------------------------
@pytest.mark.parametrize("coupling", COUPLINGS)
@pytest.mark.parametrize("lag", [0, 1, 2, 5])
def test_link_lag_shifts_the_received_signal_by_exactly_lag_samples(coupling, lag):
    n = 12

    def received(lag_):
        src, sink = Source("src", f, H), Sink("sink")
        simulate([src, sink], [Link("src", "y", "sink", "u", lag_)], n, coupling)
        assert sink.init_inputs.tolist() == [f(0)]       # initialization reads row 0 whatever the lag
        return [u[0] for _, u in sink.received], sink

    base, _ = received(0)
    delayed, sink = received(lag)
    # without delay: jacobi reads row k (one step behind), gauss-seidel the fresh row k + 1
    fresh = 1 if coupling == "gauss-seidel" else 0
    assert base == [f(k + fresh) for k in range(n)]
    # the lag shifts that by exactly `lag` samples ...
    for k in range(lag, n):
        assert delayed[k] == base[k - lag]
    # ... and before the first delayed value arrives the receiver sees the sender's initial output
    first_arrival = max(0, lag - fresh)
    assert delayed[:first_arrival] == [f(0)] * first_arrival
    assert delayed == [f(max(0, k + fresh - lag)) for k in range(n)]
    # the receiver steps over [t_k, t_k + H]
    assert [t for t, _ in sink.received] == [T0 + k * H for k in range(n)]


@pytest.mark.parametrize("coupling", COUPLINGS)
def test_initial_output_before_first_arrival_is_not_zero_history(coupling):
    """Rows before t0 hold the initial outputs (not the zeros a fresh buffer would hold), also
    for a sender whose initial output differs from what it publishes afterwards."""
    c = Constant("c", -7.0)
    integ = Integrator("integ", x0=3.0)        # publishes 3.0 at t0, then 3 + H*(-7) k
    sink = Sink("sink")
    lag = 4
    simulate([c, integ, sink], [Link("c", "y", "integ", "u"), Link("integ", "y", "sink", "u", lag)], 8, coupling)
    got = [u[0] for _, u in sink.received]
    fresh = 1 if coupling == "gauss-seidel" else 0
    # integrator row j = 3 - 3.5 j (constant input -7 from row 0 on, both couplings)
    assert got == [3.0 - 3.5 * max(0, k + fresh - lag) for k in range(8)]
    assert got[0] == 3.0


def g(j: int) -> float:
    return -500.0 - 3.0 * j


@pytest.mark.parametrize("coupling", COUPLINGS)
def test_inputs_of_one_component_from_different_rows(coupling):
    """One receiver, three inputs read from three different rows: a fresh one (sender earlier),
    a delayed one, and one from a sender later in the order; links given in another order than
    the inputs, so each input must get its own link."""
    a, sink, b = Source("a", f, H), Sink("sink", inputs=("u", "v", "w")), Source("b", g, H)
    links = [Link("b", "y", "sink", "w"), Link("a", "y", "sink", "v", 3), Link("a", "y", "sink", "u")]
    simulate([a, sink, b], links, 10, coupling)
    fresh = 1 if coupling == "gauss-seidel" else 0     # a is before sink, b after it
    # initialization reads what is published so far: a's initial output (what w gets from b, not yet
    # initialized, the contract leaves open)
    assert sink.init_inputs.tolist()[:2] == [f(0), f(0)]
    assert [u for _, u in sink.received] == [(f(k + fresh), f(max(0, k + fresh - 3)), g(k)) for k in range(10)]


# -- coupling: one step per link (jacobi), none / one per link (gauss-seidel) -----------------
def chain(n, reverse=False):
    """src -> p1 -> ... -> pn: n links of pass-throughs."""
    comps = [Source("src", f, H)] + [PassThrough(f"p{i}") for i in range(1, n + 1)]
    links = [Link("src", "y", "p1", "u")] + [Link(f"p{i}", "y", f"p{i + 1}", "u") for i in range(1, n)]
    return (comps[::-1] if reverse else comps), links


@pytest.mark.parametrize("n", [1, 3])
def test_jacobi_adds_one_step_per_link(n):
    comps, links = chain(n)
    master, _, rows = simulate(comps, links, 10, "jacobi")
    for i in range(1, n + 1):
        # initialization runs in order, so every p_i starts at f(0); then p_i lags i steps
        assert column(master, rows, f"p{i}.y").tolist() == [f(max(0, j - i)) for j in range(11)]


@pytest.mark.parametrize("n", [1, 3])
def test_jacobi_does_not_depend_on_the_order_after_initialization(n):
    comps, links = chain(n, reverse=True)
    master, _, rows = simulate(comps, links, 10, "jacobi")
    for i in range(1, n + 1):
        got = column(master, rows, f"p{i}.y")
        assert got[i:].tolist() == [f(j - i) for j in range(i, 11)]


@pytest.mark.parametrize("n", [1, 3])
def test_gauss_seidel_in_topological_order_adds_no_delay(n):
    comps, links = chain(n)
    master, _, rows = simulate(comps, links, 10, "gauss-seidel")
    for i in range(1, n + 1):
        assert column(master, rows, f"p{i}.y").tolist() == [f(j) for j in range(11)]


@pytest.mark.parametrize("n", [1, 3])
def test_gauss_seidel_in_reverse_order_adds_one_step_per_link(n):
    comps, links = chain(n, reverse=True)
    master, _, rows = simulate(comps, links, 10, "gauss-seidel")
    for i in range(1, n + 1):
        got = column(master, rows, f"p{i}.y")
        assert got[i:].tolist() == [f(j - i) for j in range(i, 11)]


@pytest.mark.parametrize("coupling", COUPLINGS)
def test_lag_adds_to_the_coupling_delay(coupling):
    """A lag of L on a link of a pass-through chain adds exactly L steps to the coupling's own."""
    comps, _ = chain(2)
    lag = 3
    links = [Link("src", "y", "p1", "u"), Link("p1", "y", "p2", "u", lag)]
    master, _, rows = simulate(comps, links, 12, coupling)
    per_link = 1 if coupling == "jacobi" else 0
    total = 2 * per_link + lag
    got = column(master, rows, "p2.y")
    assert got[total:].tolist() == [f(j - total) for j in range(total, 13)]
    assert got[:total].tolist() == [f(0)] * total


# -- multi-rate ---------------------------------------------------------------------------------
@pytest.mark.parametrize("coupling", COUPLINGS)
def test_multirate_sender_steps_every_n_rounds_and_publishes_when_its_step_ends(coupling):
    n, rounds = 3, 12
    log: list = []
    slow = Source("slow", f, H, log=log)
    sink = Sink("sink", log=log)
    master, _, rows = simulate([slow, sink], [Link("slow", "y", "sink", "u")], rounds, coupling,
                               rates={"slow": n}, log=log)
    # steps over [t_{mn}, t_{(m+1)n}] with step n H ...
    assert slow.steps == [(T0 + m * n * H, n * H) for m in range(rounds // n)]
    # ... taken in round mn (jacobi: due at k % n == 0) or (m+1)n - 1 (gauss-seidel: (k+1) % n == 0)
    due = [m * n for m in range(4)] if coupling == "jacobi" else [m * n + n - 1 for m in range(4)]
    assert round_of_each_step(log, "slow") == due
    # published at t_{(m+1)n}, held in between: row j = f(n floor(j / n)) for both couplings
    assert column(master, rows, "slow.y").tolist() == [f(n * (j // n)) for j in range(rounds + 1)]
    # a fast receiver sees the held value: row k (jacobi) or row k + 1 (gauss-seidel, sender earlier)
    fresh = 1 if coupling == "gauss-seidel" else 0
    assert [u[0] for _, u in sink.received] == [f(n * ((k + fresh) // n)) for k in range(rounds)]
    assert sink.steps == [(T0 + k * H, H) for k in range(rounds)]


@pytest.mark.parametrize("coupling", COUPLINGS)
def test_multirate_receiver_samples_its_inputs_once_per_step(coupling):
    n, rounds = 3, 12
    src, slow = Source("src", f, H), PassThrough("slow")
    master, _, rows = simulate([src, slow], [Link("src", "y", "slow", "u")], rounds, coupling, rates={"slow": n})
    got = column(master, rows, "slow.y").tolist()
    if coupling == "jacobi":
        # due at round mn, reads row mn, publishes at t_{(m+1)n}
        assert [u[0] for u in slow.pushed] == [f(m * n) for m in range(4)]
        assert got == [f(0) if j < n else f(n * (j // n - 1)) for j in range(rounds + 1)]
    else:
        # due at round (m+1)n - 1, reads the just published row (m+1)n, publishes it at t_{(m+1)n}
        assert [u[0] for u in slow.pushed] == [f((m + 1) * n) for m in range(4)]
        assert got == [f(n * (j // n)) for j in range(rounds + 1)]
    assert slow.steps == [(T0 + m * n * H, n * H) for m in range(4)]


@pytest.mark.parametrize("coupling", COUPLINGS)
def test_multirate_integrator_uses_its_own_step(coupling):
    """x += (n H) u once per n base steps: with u = 3, n = 2, H = 0.5 each step adds 3."""
    c, integ = Constant("c", 3.0), Integrator("integ", x0=1.0)
    master, _, rows = simulate([c, integ], [Link("c", "y", "integ", "u")], 10, coupling, rates={"integ": 2})
    assert column(master, rows, "integ.y").tolist() == [1.0 + 3.0 * (j // 2) for j in range(11)]


@pytest.mark.parametrize("coupling", COUPLINGS)
def test_delay_of_a_multirate_sender(coupling):
    """A slow sender (rate 2) on a link with lag 4 (two of its steps): the held signal, shifted 4."""
    n, lag, rounds = 2, 4, 14
    slow, sink = Source("slow", f, H), Sink("sink")
    simulate([slow, sink], [Link("slow", "y", "sink", "u", lag)], rounds, coupling, rates={"slow": n})
    fresh = 1 if coupling == "gauss-seidel" else 0
    published = [f(n * (j // n)) for j in range(rounds + 1)]   # row j of the sender
    assert [u[0] for _, u in sink.received] == [published[max(0, k + fresh - lag)] for k in range(rounds)]


# -- time ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("coupling", COUPLINGS)
def test_times_come_from_the_integer_counter(coupling):
    h, t0, rounds, n = 0.1, 0.7, 1000, 4
    direct = [t0 + k * h for k in range(rounds + 1)]
    accumulated = [t0]
    for _ in range(rounds):
        accumulated.append(accumulated[-1] + h)
    assert accumulated != direct   # so the assertions below can tell the two apart

    c, fast, slow = Constant("c", 1.0), Sink("fast"), Sink("slow")
    seen: list[tuple[int, float]] = []
    master = MasterAlgorithm([c, fast, slow], [Link("c", "y", "fast", "u"), Link("c", "y", "slow", "u")],
                             {"slow": n}, coupling, h, t0)
    master.initialize(STOP)
    outcome = master.run(rounds, lambda k, t, row: seen.append((k, t)) and False)
    assert c.calls[0] == ("setup", t0, STOP)
    assert fast.steps == [(direct[k], h) for k in range(rounds)]
    assert slow.steps == [(direct[m * n], n * h) for m in range(rounds // n)]
    assert seen == [(k, direct[k]) for k in range(1, rounds + 1)]
    assert outcome == Outcome(rounds, direct[rounds], None, False)
    assert master.time_of(rounds) == direct[rounds]


# -- ending a run -------------------------------------------------------------------------------
@pytest.mark.parametrize("coupling", COUPLINGS)
def test_a_discarded_step_stops_the_run(coupling):
    log: list = []
    a = Source("a", f, H, log=log)
    b = PassThrough("b", log=log, discard_at=4)       # its 5th step, in round 4, is discarded
    c = Sink("c", log=log)
    master, outcome, rows = simulate([a, b, c], [Link("a", "y", "b", "u"), Link("b", "y", "c", "u")], 10,
                                     coupling, log=log)
    assert outcome == Outcome(rounds=4, time=T0 + 4 * H, discarded_by="b", stopped=False)
    assert master.k == 4
    assert len(rows) == 1 + 4                 # observe saw rounds 0..3 only
    assert len(a.steps) == 5                  # a went first in round 4
    assert len(b.steps) == 5
    assert len(c.steps) == 4                  # nobody after b steps in the discarded round
    assert b.calls[-1][0] == "do_step"        # no pull_outputs after the discarded step
    assert [e for e in log if e[0] != "observe"][-1] == ("b", "do_step", T0 + 4 * H, H)


@pytest.mark.parametrize("coupling", COUPLINGS)
def test_observe_returning_true_stops_the_run(coupling):
    a, b = Source("a", f, H), PassThrough("b")
    calls: list[int] = []
    master, outcome, rows = simulate([a, b], [Link("a", "y", "b", "u")], 10, coupling,
                                     stop_when=lambda k: calls.append(k) or k == 3)
    assert outcome == Outcome(rounds=3, time=T0 + 3 * H, discarded_by=None, stopped=True)
    assert calls == [1, 2, 3]
    assert len(a.steps) == len(b.steps) == 3


@pytest.mark.parametrize("coupling", COUPLINGS)
def test_a_full_run_reports_rounds_and_time(coupling):
    a, b = Source("a", f, H), PassThrough("b")
    _, outcome, rows = simulate([a, b], [Link("a", "y", "b", "u")], 7, coupling)
    assert outcome == Outcome(rounds=7, time=T0 + 7 * H, discarded_by=None, stopped=False)
    assert len(rows) == 8


def test_close_closes_every_component_once_in_order():
    log: list = []
    comps = [Source("a", f, H, log=log), PassThrough("b", log=log), Sink("c", log=log)]
    master, _, _ = simulate(comps, [Link("a", "y", "b", "u"), Link("b", "y", "c", "u")], 3, "jacobi")
    master.close()
    assert [c.closed for c in comps] == [1, 1, 1]
    assert log[-3:] == [("a", "close"), ("b", "close"), ("c", "close")]


# -- call order ---------------------------------------------------------------------------------
@pytest.mark.parametrize("coupling", COUPLINGS)
def test_call_order(coupling):
    log: list = []
    src, p = Source("src", f, H, log=log), PassThrough("p", log=log)
    master = MasterAlgorithm([src, p], [Link("src", "y", "p", "u")], {}, coupling, H, T0)
    master.initialize(STOP)
    master.run(2)
    master.close()
    fresh = 1 if coupling == "gauss-seidel" else 0
    expected = [
        ("src", "setup", T0, STOP), ("p", "setup", T0, STOP),
        ("src", "exit_initialization", ()), ("p", "exit_initialization", (f(0),)),   # inputs written first
    ]
    for k in range(2):
        expected += [("src", "push_inputs", ()), ("src", "do_step", T0 + k * H, H), ("src", "pull_outputs"),
                     ("p", "push_inputs", (f(k + fresh),)), ("p", "do_step", T0 + k * H, H), ("p", "pull_outputs")]
    expected += [("src", "close"), ("p", "close")]
    assert log == expected


# -- construction errors ------------------------------------------------------------------------
def test_an_input_without_a_link_is_named():
    src, sink = Source("src", f, H), Sink("sink", inputs=("force", "torque"))
    with pytest.raises(ValueError) as err:
        MasterAlgorithm([src, sink], [Link("src", "y", "sink", "force")], {}, "jacobi", H, T0)
    text = str(err.value)
    assert "sink" in text and "torque" in text and "force" not in text


@pytest.mark.parametrize("coupling", ["newton", "Jacobi", ""])
def test_an_invalid_coupling_raises(coupling):
    with pytest.raises(ValueError, match="coupling"):
        MasterAlgorithm([Constant("c", 1.0)], [], {}, coupling, H, T0)


# -- manipulators ---------------------------------------------------------------------------------
class Override:
    """Holds `component`'s first input at `value` for the steps starting in rounds [start, end)."""

    def __init__(self, comp, start, end, value=-1.0):
        self.comp, self.component, self.start, self.end, self.value = comp, comp.name, start, end, value
        self.seen = []

    def before_step(self, first):
        self.seen.append(first)
        if self.start <= first < self.end:
            self.comp.inputs[0] = self.value


@pytest.mark.parametrize("coupling", COUPLINGS)
@pytest.mark.parametrize("rate", [1, 2])
def test_a_manipulator_acts_before_each_step_of_its_component_after_its_inputs_are_gathered(coupling, rate):
    src = Source("src", f, H)
    sink = Sink("sink")
    override = Override(sink, 4, 8)
    master = MasterAlgorithm([src, sink], [Link("src", "y", "sink", "u")], {"sink": rate}, coupling, H, T0,
                             manipulators=[override])
    master.initialize(STOP)
    master.run(12)
    starts = [round((t - T0) / H) for t, _ in sink.steps]
    assert override.seen == starts == list(range(0, 12, rate))
    for first, (time, received) in zip(starts, sink.received):
        held = 4 <= first < 8
        assert (received[0] == -1.0) == held, (first, received)
    # outside the window the connection's value is back, as without the manipulator
    plain = Sink("sink")
    again = MasterAlgorithm([Source("src", f, H), plain], [Link("src", "y", "sink", "u")], {"sink": rate},
                            coupling, H, T0)
    again.initialize(STOP)
    again.run(12)
    assert [r for s, r in zip(starts, sink.received) if not 4 <= s < 8] == \
        [r for s, r in zip(starts, plain.received) if not 4 <= s < 8]


def test_a_manipulator_of_an_unknown_component_is_refused():
    with pytest.raises(ValueError, match="a manipulator of 'ghost': no such component"):
        MasterAlgorithm([Constant("c", 1.0)], [], {}, "jacobi", H, T0,
                        manipulators=[Override(Sink("ghost"), 0, 1)])
