"""The co-simulation master (cosim/master.py) against docs/model.md section 6, with fake components.

Conventions in the hand derivations below: tick k is t = k ms; the base step is
1 ms unless stated; "Counter(3)" means a Counter stepping every 3 ms. A Counter's
output n is the number of steps it has taken, so it reads k at tick k when it
steps every tick. Gain: y = 10 u (feedthrough). Recorder: records its held input
at each do_step; no feedthrough. Inputs start at 0. An instance is stepped from t
only if t + its step <= stop.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from cosim.errors import ComponentError, ConfigError
from cosim.runtime.master import Master
from cosim.runtime.protocols import RunResult
from cosim.system.system import Connection, Instance, System, data_flow_order

from fakes import MS, Counter, Failing, Gain, Recorder, RecordingObserver, component_error

GS, JACOBI = "gauss-seidel", "jacobi"


# -- helpers --------------------------------------------------------------------------------------

def connect(spec: str) -> Connection:
    """'A.y -> B.u' -> Connection('A', 'y', 'B', 'u')."""
    src, dst = (s.strip() for s in spec.split("->"))
    (s, o), (d, i) = src.split("."), dst.split(".")
    return Connection(s, o, d, i)


def make_system(rated, connections, *, algorithm=GS, stop_ms=5, base_ms=1, start_ms=0) -> System:
    """`rated`: [(component, step in ms)]."""
    return System([Instance(c.name, type(c).__name__, round(step * MS)) for c, step in rated],
                  [connect(s) for s in connections], round(base_ms * MS), round(stop_ms * MS),
                  start_ns=round(start_ms * MS), algorithm=algorithm)


def make_master(rated, connections, *, observers=(), **kw) -> Master:
    return Master(make_system(rated, connections, **kw), [c for c, _ in rated], observers)


def ticks(log: list) -> list[list[tuple]]:
    """Split a call log written with `progress=marker(log)` into one list of calls per tick."""
    out, cur = [], []
    for entry in log:
        if entry[0] == "tick":
            out.append(cur)
            cur = []
        elif entry[1] not in ("initialize", "close"):
            cur.append(entry)
    return out


def marker(log: list):
    return lambda t_ns: log.append(("tick", t_ns))


CHAIN = ["Counter.n -> Gain.u", "Gain.y -> Recorder.u"]


def chain(log, steps=(1, 1, 1)):
    c, g, r = Counter("Counter", log), Gain("Gain", log), Recorder("Recorder", log)
    return c, g, r, list(zip((c, g, r), steps))


# -- 1. Gauss-Seidel at the base step ---------------------------------------------------------------

def test_gauss_seidel_propagates_through_feedthrough_at_the_same_instant():
    # Tick k: Counter reads n = k; Gain gets u = k and reads y = 10 k; Recorder gets
    # u = 10 k; then all step. Stop 5 ms: steps at t = 0..4 ms (5 + 1 > 5).
    log = []
    c, g, r, rated = chain(log)
    result = make_master(rated, CHAIN, algorithm=GS, stop_ms=5).run()
    assert result.outcome == "complete"
    assert r.seen == [0, 10, 20, 30, 40]
    assert g.seen == [0, 1, 2, 3, 4]
    assert r.step_times_ms == [0, 1, 2, 3, 4]
    assert result.end_ns == 5 * MS


def test_gauss_seidel_call_order_per_tick():
    # Per tick: (1) read the non-feedthrough instances (Counter, Recorder, any order),
    # (2) Gain: set from Counter's fresh output, then read, (3) set Recorder's input from
    # Gain's fresh output, (5) all doSteps. The final tick (t = 5 ms) has no steps.
    log = []
    c, g, r, rated = chain(log)
    make_master(rated, CHAIN, algorithm=GS, stop_ms=5).run(progress=marker(log), progress_every=1)
    per_tick = ticks(log)
    assert len(per_tick) == 6
    for k, calls in enumerate(per_tick):
        assert set(calls[:2]) == {("Counter", "get"), ("Recorder", "get")}, k
        assert calls[2:4] == [("Gain", "set", (k,)), ("Gain", "get")], k
        assert calls[4] == ("Recorder", "set", (10 * k,)), k
        steps = calls[5:]
        if k < 5:
            assert sorted(steps) == sorted((n, "step", k * MS) for n in ("Counter", "Gain", "Recorder")), k
        else:
            assert steps == [], k


def test_initialize_and_close_bracket_the_run():
    log = []
    c, g, r, rated = chain(log)
    make_master(rated, CHAIN, stop_ms=3, start_ms=1).run()
    names = {"Counter", "Gain", "Recorder"}
    assert {e[0] for e in log[:3]} == names and all(e[1] == "initialize" for e in log[:3])
    assert {e[0] for e in log[-3:]} == names and all(e[1] == "close" for e in log[-3:])
    assert c.init_args == pytest.approx((0.001, 0.003))
    assert [x.closed for x in (c, g, r)] == [1, 1, 1]


# -- 2. Jacobi at the base step ---------------------------------------------------------------------

def test_jacobi_chain_values():
    # Rule: read every due output, then set every due input, then step.
    # Tick k: Counter reads k; Gain reads 10 * (its u, set at tick k-1 to k-1), i.e.
    # 10 (k-1), and 10 * 0 = 0 at k = 0 (inputs start at 0); then Gain.u = k and
    # Recorder.u = 10 (k-1). So Recorder sees 0, 0, 10, 20, 30 at t = 0..4 ms: one step
    # of delay over the whole chain (it comes from the feedthrough instance, whose output
    # is read before its input is updated); Gain itself sees Counter without delay.
    log = []
    c, g, r, rated = chain(log)
    result = make_master(rated, CHAIN, algorithm=JACOBI, stop_ms=5).run()
    assert result.outcome == "complete"
    assert r.seen == [0, 0, 10, 20, 30]
    assert g.seen == [0, 1, 2, 3, 4]


def test_jacobi_call_order_per_tick():
    log = []
    c, g, r, rated = chain(log)
    make_master(rated, CHAIN, algorithm=JACOBI, stop_ms=5).run(progress=marker(log), progress_every=1)
    per_tick = ticks(log)
    assert len(per_tick) == 6
    # the start time exchanges in data-flow order: sources without feedthrough, then Gain, then Recorder
    assert set(per_tick[0][:2]) == {("Counter", "get"), ("Recorder", "get")}
    assert per_tick[0][2:5] == [("Gain", "set", (0.0,)), ("Gain", "get"), ("Recorder", "set", (0.0,))]
    assert len(per_tick[0]) == 8 and all(e[1] == "step" for e in per_tick[0][5:])
    for k, calls in enumerate(per_tick[1:], start=1):
        assert set(calls[:3]) == {("Counter", "get"), ("Gain", "get"), ("Recorder", "get")}, k
        assert set(calls[3:5]) == {("Gain", "set", (k,)), ("Recorder", "set", (10 * max(k - 1, 0),))}, k
        assert len(calls) == (8 if k < 5 else 5), k
        assert all(e[1] == "step" for e in calls[5:]), k


def test_jacobi_first_step_sees_consistent_initial_inputs():
    # Counter starts at n = 5. At the start time the exchange follows the data flow, so
    # Gain is set to 5 before it is read and Recorder's first step holds 50 (as libcosim
    # and ecos resolve initial values); without that rule it would hold Gain's 10 * 0.
    # From tick 1 on it is Jacobi: tick 1 reads Gain's 10 * 5 (set at tick 0) while Counter
    # reads 6, so Recorder holds 50, then 60, 70, 80.
    log = []
    c, g, r, rated = chain(log)
    c.n = 5
    make_master(rated, CHAIN, algorithm=JACOBI, stop_ms=5).run()
    assert r.seen == [50, 50, 60, 70, 80]
    assert g.seen == [5, 6, 7, 8, 9]


@pytest.mark.parametrize("algorithm", [GS, JACOBI])
def test_connection_between_instances_without_feedthrough_has_no_delay(algorithm):
    # Counter -> Recorder directly. At tick k Counter's output is its state at k (n = k);
    # under both rules it is read, then set into Recorder, then Recorder steps: sees k.
    # (Spec 6 says Jacobi adds "one communication step per connection"; its stated rule,
    # which the code follows, adds none on a connection out of a non-feedthrough instance.)
    log = []
    c, r = Counter("Counter", log), Recorder("Recorder", log)
    make_master([(c, 1), (r, 1)], ["Counter.n -> Recorder.u"], algorithm=algorithm, stop_ms=5).run()
    assert r.seen == [0, 1, 2, 3, 4]


def test_several_connections_between_one_pair_map_each_output_to_its_input():
    # Counter.n -> Recorder.v and Counter.neg -> Recorder.u (crossed on purpose): at tick
    # k Recorder holds u = -k, v = k.
    log = []
    c, r = Counter("Counter", log), Recorder("Recorder", log)
    make_master([(c, 1), (r, 1)], ["Counter.n -> Recorder.v", "Counter.neg -> Recorder.u"],
                stop_ms=3).run()
    assert [u for _, _, u in r.steps] == [(0, 0), (-1, 1), (-2, 2)]


# -- 3. Mixed rates ---------------------------------------------------------------------------------
# Stop 10 ms, base 1 ms. A 3 ms instance is due at ticks 0, 3, 6, 9 and stepped at 0, 3, 6
# only (9 + 3 > 10). A 1 ms instance is stepped at 0..9.

@pytest.mark.parametrize("algorithm, expected", [
    # GS: Recorder at tick k in {0, 3, 6} gets Gain's fresh 10 k.
    (GS, [0, 30, 60]),
    # Jacobi: Gain read at tick k is 10 (k-1) (0 at k = 0): 0, 20, 50.
    (JACOBI, [0, 20, 50]),
])
def test_fast_source_slow_consumer(algorithm, expected):
    log = []
    c, g, r, rated = chain(log, steps=(1, 1, 3))
    result = make_master(rated, CHAIN, algorithm=algorithm, stop_ms=10).run()
    assert r.seen == expected
    assert r.step_times_ms == [0, 3, 6]
    assert r.step_sizes_ms == [3, 3, 3]
    assert c.step_times_ms == list(range(10)) and c.step_sizes_ms == [1] * 10
    # the slow instance's inputs are held between its points: set only when due
    assert sum(1 for e in log if e[:2] == ("Recorder", "set")) == 4
    assert result.steps == {"Counter": 10, "Gain": 10, "Recorder": 3}


@pytest.mark.parametrize("algorithm, expected", [
    # Counter(3) is read at ticks 0, 3, 6, 9 as n = 0, 1, 2, 3 and held in between.
    # GS: Recorder at tick k sees 10 * floor(k / 3).
    (GS, [0, 0, 0, 10, 10, 10, 20, 20, 20, 30]),
    # Jacobi: Gain read at tick k is 10 * (u set at k-1) = 10 floor((k-1) / 3); 0 at k = 0.
    (JACOBI, [0, 0, 0, 0, 10, 10, 10, 20, 20, 20]),
])
def test_slow_source_fast_consumer_sees_zero_order_hold(algorithm, expected):
    log = []
    c, g, r, rated = chain(log, steps=(3, 1, 1))
    make_master(rated, CHAIN, algorithm=algorithm, stop_ms=10).run()
    assert r.seen == expected
    assert r.step_times_ms == list(range(10))
    assert c.step_times_ms == [0, 3, 6] and c.step_sizes_ms == [3, 3, 3]
    assert sum(1 for e in log if e[:2] == ("Counter", "get")) == 4  # read only when due


@pytest.mark.parametrize("algorithm, expected", [
    # Gain(3) between two 1 ms instances. GS: Gain is due at 0, 3, 6, 9, gets u = k and
    # reads 10 k; held in between: Recorder at tick k sees 30 floor(k / 3).
    (GS, [0, 0, 0, 30, 30, 30, 60, 60, 60, 90]),
    # Jacobi: at tick 3j Gain reads 10 * (u set at tick 3(j-1)) = 30 (j-1), 0 for j = 0,
    # held for three ticks: Recorder sees 30 max(floor(k/3) - 1, 0).
    (JACOBI, [0, 0, 0, 0, 0, 0, 30, 30, 30, 60]),
])
def test_slow_feedthrough_instance_holds_its_output_and_inputs(algorithm, expected):
    log = []
    c, g, r, rated = chain(log, steps=(1, 3, 1))
    make_master(rated, CHAIN, algorithm=algorithm, stop_ms=10).run()
    assert r.seen == expected
    assert g.seen == [0, 3, 6]
    assert g.step_times_ms == [0, 3, 6] and g.step_sizes_ms == [3, 3, 3]
    assert sum(1 for e in log if e[:2] == ("Gain", "set")) == 4
    assert sum(1 for e in log if e[:2] == ("Gain", "get")) == 4


def test_instance_is_not_stepped_past_the_stop_time_but_observed_at_its_last_point():
    # Stop 10 ms, 3 ms instance: points 0, 3, 6, 9; steps from 0, 3, 6 (9 + 3 > 10).
    log = []
    c, r = Counter("Counter", log), Recorder("Recorder", log)
    obs = RecordingObserver()
    result = make_master([(c, 1), (r, 3)], ["Counter.n -> Recorder.u"], stop_ms=10,
                         observers=[obs]).run()
    assert r.step_times_ms == [0, 3, 6]
    assert obs.times(1) == [0, 3 * MS, 6 * MS, 9 * MS]
    assert obs.times(0)[-1] == 10 * MS
    assert result.end_ns == 10 * MS
    # the last point's values are those after the exchange at 9 ms: Counter's n = 9
    assert obs.series(1)[-1][0] == 9


def test_steps_are_counted_from_the_start_time():
    # start 2 ms, stop 8 ms, 3 ms instance: points 2, 5, 8; steps from 2 and 5.
    log = []
    c, r = Counter("Counter", log), Recorder("Recorder", log)
    make_master([(c, 1), (r, 3)], ["Counter.n -> Recorder.u"], start_ms=2, stop_ms=8).run()
    assert r.step_times_ms == [2, 5]
    assert c.step_times_ms == [2, 3, 4, 5, 6, 7]
    assert r.seen == [0, 3]  # Counter had taken 0 steps at 2 ms, 3 at 5 ms


# -- 4. Observers -----------------------------------------------------------------------------------

def test_observer_sees_every_due_instance_at_every_point_including_the_last():
    # Stop 10 ms; steps 1, 2, 3 ms -> floor(10/step) + 1 = 11, 6, 4 points each.
    # Recorder's logged [u, v, y] at its points 0, 3, 6, 9 (GS): Gain(2) last updated at
    # tick 0, 2, 6, 8 -> u = 0, 20, 60, 80; its step at t uses that same u.
    log = []
    c, g, r, rated = chain(log, steps=(1, 2, 3))
    obs, obs2 = RecordingObserver(), RecordingObserver()
    result = make_master(rated, CHAIN, stop_ms=10, observers=[obs, obs2]).run()
    for i, step in enumerate((1, 2, 3)):
        times = obs.times(i)
        assert len(times) == math.floor(10 / step) + 1
        assert times == sorted(times)
        assert times == [k * step * MS for k in range(len(times))]
    assert [v[0] for v in obs.series(2)] == [0, 20, 60, 80]
    assert r.seen == [0, 20, 60]
    assert len(obs.finished) == 1 and obs.finished[0] is result
    assert result.outcome == "complete" and result.end_ns == 10 * MS
    assert result.steps == {"Counter": 10, "Gain": 5, "Recorder": 3}
    assert obs.statuses == []
    assert len(obs2.values) == len(obs.values) and len(obs2.finished) == 1


def test_observation_comes_after_the_exchange_and_before_the_step():
    log = []
    c, g, r, rated = chain(log)
    obs = RecordingObserver()
    make_master(rated, CHAIN, stop_ms=3, observers=[obs]).run(progress=marker(log), progress_every=1)
    for k, calls in enumerate(ticks(log)):
        first_logged = min(n for n, e in enumerate(calls) if e[1] == "logged")
        last_set = max(n for n, e in enumerate(calls) if e[1] == "set")
        steps = [n for n, e in enumerate(calls) if e[1] == "step"]
        assert last_set < first_logged, k
        assert all(n > first_logged for n in steps), k


def test_component_messages_are_relayed_to_observers():
    # The message arises during Counter's step from 1 ms and is drained at its next point.
    log = []
    c, r = Counter("Counter", log), Recorder("Recorder", log)
    original = c.advance

    def advance(t_ns, h_ns):
        if t_ns == 1 * MS:
            c.pending_messages.append(("warning", "hello"))
        original(t_ns, h_ns)

    c.advance = advance
    obs = RecordingObserver()
    make_master([(c, 1), (r, 1)], ["Counter.n -> Recorder.u"], stop_ms=4, observers=[obs]).run()
    assert obs.statuses == [(2 * MS, "warning", "Counter: hello")]


class Watching(RecordingObserver):
    """An observer that asks only for some instances' values (Observer.instances)."""

    def __init__(self, instances):
        super().__init__()
        self.instances = set(instances)


def test_observer_instances_attribute_filters_values_and_unwanted_instances_are_not_read():
    log = []
    c, g, r, rated = chain(log)
    only_gain = Watching({1})
    make_master(rated, CHAIN, stop_ms=3, observers=[only_gain]).run()
    assert {i for i, _, _ in only_gain.values} == {1}
    assert only_gain.times(1) == [0, 1 * MS, 2 * MS, 3 * MS]
    assert [e[0] for e in log if e[1] == "logged"] == ["Gain"] * 4


def test_messages_of_an_instance_no_observer_watches_are_still_drained_and_relayed():
    # Counter warns during its step from 1 ms; the only observer watches Recorder alone.
    # The status should still reach the observer, and Counter's message queue must be
    # drained (a real FMUSlave otherwise keeps every message of the run in memory).
    log = []
    c, r = Counter("Counter", log), Recorder("Recorder", log)
    original = c.advance

    def advance(t_ns, h_ns):
        if t_ns == 1 * MS:
            c.pending_messages.append(("warning", "hello"))
        original(t_ns, h_ns)

    c.advance = advance
    obs = Watching({1})
    make_master([(c, 1), (r, 1)], ["Counter.n -> Recorder.u"], stop_ms=4, observers=[obs]).run()
    assert c.pending_messages == []
    assert [s[1:] for s in obs.statuses] == [("warning", "Counter: hello")]


# -- 5. Data-flow order -----------------------------------------------------------------------------

def test_declaration_order_does_not_change_gauss_seidel_results():
    # Gain declared before its source: same as the in-order chain, 10 k at tick k.
    log = []
    c, g, r = Counter("Counter", log), Gain("Gain", log), Recorder("Recorder", log)
    make_master([(r, 1), (g, 1), (c, 1)], CHAIN, stop_ms=5).run()
    assert r.seen == [0, 10, 20, 30, 40]


def test_feedthrough_chain_declared_backwards_is_visited_in_data_flow_order():
    # Counter -> G1 -> G2 -> Recorder declared as G2, Recorder, G1, Counter. In data-flow
    # order G1 = 10 k, G2 = 100 k at tick k. Visiting G2 first would give 100 (k-1).
    log = []
    c, g1, g2, r = Counter("Counter", log), Gain("G1", log), Gain("G2", log), Recorder("Recorder", log)
    m = make_master([(g2, 1), (r, 1), (g1, 1), (c, 1)],
                    ["Counter.n -> G1.u", "G1.y -> G2.u", "G2.y -> Recorder.u"], stop_ms=5)
    assert m.order == [2, 0]  # G1, then G2
    m.run()
    assert r.seen == [0, 100, 200, 300, 400]


@pytest.mark.parametrize("connections", [
    ["A.y -> B.u", "B.y -> A.u"],
    ["A.y -> A.u"],
])
def test_algebraic_loop_is_a_config_error_at_construction(connections):
    log = []
    a, b = Gain("A", log), Gain("B", log)
    with pytest.raises(ConfigError, match="algebraic loop"):
        make_master([(a, 1), (b, 1)], connections)
    assert log == []  # nothing was called


def test_loop_through_an_instance_without_feedthrough_is_allowed():
    log = []
    g, r = Gain("Gain", log), Recorder("Recorder", log)
    m = make_master([(g, 1), (r, 1)], ["Gain.y -> Recorder.u", "Recorder.y -> Gain.u"])
    assert m.order == [0]
    assert m.run().outcome == "complete"


def test_data_flow_order_directly():
    names = ["a", "b", "c", "d"]
    ft = [True, True, False, True]
    # d -> a -> b among feedthrough instances
    assert data_flow_order(names, ft, [(0, 1), (3, 0)]) == [3, 0, 1]
    # no constraints: declaration order of the feedthrough instances
    assert data_flow_order(names, ft, []) == [0, 1, 3]
    # an edge through the non-feedthrough c does not constrain: b -> c -> a
    assert data_flow_order(names, ft, [(1, 2), (2, 0)]) == [0, 1, 3]
    # a <-> b is a loop; d is not part of it and is not named
    with pytest.raises(ConfigError, match="algebraic loop") as info:
        data_flow_order(names, ft, [(0, 1), (1, 0)])
    assert "a, b" in str(info.value) and "d" not in str(info.value).split(":")[-1]
    with pytest.raises(ConfigError, match="algebraic loop.*b"):
        data_flow_order(names, ft, [(1, 1)])
    # a non-feedthrough instance feeding itself is fine
    assert data_flow_order(names, ft, [(2, 2)]) == [0, 1, 3]


# -- 6. Failures ------------------------------------------------------------------------------------

def failing_run(exc, observers=()):
    log = []
    c, g, r = Counter("Counter", log), Gain("Gain", log), Recorder("Recorder", log)
    boom = Failing("Boom", log, at_ns=5 * MS, exc=exc)
    m = make_master([(c, 1), (g, 1), (boom, 1), (r, 1)], CHAIN, stop_ms=10, observers=observers)
    return m.run(), (c, g, boom, r)


def test_component_error_ends_the_run_as_failed_and_closes_everything():
    obs = RecordingObserver()
    result, comps = failing_run(component_error("Boom", "diverged"), [obs])
    assert result.outcome == "failed"
    assert result.end_ns == 5 * MS
    assert result.failed_instance == "Boom"
    assert result.messages == ["diverged"]
    assert "Boom" in result.error and "diverged" in result.error
    assert result.steps["Boom"] == 5  # from 0..4 ms
    assert [c.closed for c in comps] == [1, 1, 1, 1]
    assert max(t for _, t, _ in obs.values) == 5 * MS
    assert obs.statuses == [(5 * MS, "error", result.error)]
    assert obs.finished == [result]


def test_keyboard_interrupt_ends_the_run_as_interrupted_and_closes_everything():
    obs = RecordingObserver()
    result, comps = failing_run(KeyboardInterrupt(), [obs])
    assert result.outcome == "interrupted"
    assert result.end_ns == 5 * MS
    assert result.failed_instance is None
    assert [c.closed for c in comps] == [1, 1, 1, 1]
    assert len(obs.statuses) == 1 and obs.statuses[0][:2] == (5 * MS, "error")
    assert obs.finished == [result]


@pytest.mark.parametrize("k", [0, 1, 4, 10])
def test_stop_requested_at_tick_k_ends_the_run_there_as_interrupted(k):
    # asked once before each tick; from tick k on it answers: ticks 0 .. k-1 ran, tick k did not
    log, obs, asked = [], RecordingObserver(), []
    c, g, r, rated = chain(log)

    def stop_requested():
        asked.append(len(asked))
        return "interrupted by SIGTERM" if len(asked) > k else None

    result = make_master(rated, CHAIN, observers=[obs], stop_ms=10).run(stop_requested=stop_requested)
    assert result.outcome == "interrupted" and result.error == "interrupted by SIGTERM"
    assert result.end_ns == k * MS and len(asked) == k + 1
    assert result.steps == {"Counter": k, "Gain": k, "Recorder": k}
    assert obs.times(0) == [t * MS for t in range(k)]
    assert [x.closed for x in (c, g, r)] == [1, 1, 1]
    assert obs.statuses == [(k * MS, "error", "interrupted by SIGTERM")] and obs.finished == [result]


def test_stop_never_requested_runs_to_the_end_asking_once_per_tick():
    asked = []
    _, _, _, rated = chain([])
    result = make_master(rated, CHAIN, stop_ms=5).run(stop_requested=lambda: asked.append(1))
    assert result.outcome == "complete" and result.end_ns == 5 * MS and len(asked) == 6


def test_unexpected_exception_in_a_component_fails_the_run_and_closes_everything():
    obs = RecordingObserver()
    err = ValueError("not a ComponentError")
    log = []
    c, r = Counter("Counter", log), Failing("Boom", log, at_ns=2 * MS, exc=err)
    m = make_master([(c, 1), (r, 1)], [], stop_ms=5, observers=[obs])
    result = m.run()
    assert result.outcome == "failed" and result.end_ns == 2 * MS
    assert result.error == "ValueError: not a ComponentError"
    assert m.exception is err
    assert (c.closed, r.closed) == (1, 1)
    assert obs.statuses == [(2 * MS, "error", result.error)] and obs.finished == [result]


def test_an_observer_that_raises_fails_the_run_but_everything_is_closed_and_finished():
    class Raising(RecordingObserver):
        def on_values(self, instance, t_ns, values):
            if t_ns == 3 * MS:
                raise ValueError("NaN is not JSON")
            super().on_values(instance, t_ns, values)

    log = []
    c, g, r, rated = chain(log)
    bad, good = Raising(), RecordingObserver()
    result = make_master(rated, CHAIN, stop_ms=5, observers=[bad, good]).run()
    assert result.outcome == "failed" and result.end_ns == 3 * MS
    assert "NaN is not JSON" in result.error
    assert [x.closed for x in (c, g, r)] == [1, 1, 1]
    assert bad.finished == [result] and good.finished == [result]
    assert r.step_times_ms == [0, 1, 2]  # nothing stepped from the point that failed


def test_failure_in_initialize_still_closes_everything():
    log = []
    c, r = Counter("Counter", log), Recorder("Recorder", log)

    def initialize(start, stop):
        raise ComponentError("Recorder", "fmi2ExitInitializationMode", "Error", ["bad parameter"])

    r.initialize = initialize
    result = make_master([(c, 1), (r, 1)], ["Counter.n -> Recorder.u"], start_ms=2, stop_ms=5).run()
    assert result.outcome == "failed" and result.failed_instance == "Recorder"
    assert result.end_ns == 2 * MS
    assert c.steps == [] and r.steps == []
    assert (c.closed, r.closed) == (1, 1)


def test_a_failing_close_does_not_stop_the_others_closing():
    log = []
    c, g, r = Counter("Counter", log), Gain("Gain", log), Recorder("Recorder", log)

    def close():
        g.closed += 1
        raise RuntimeError("cannot free")

    g.close = close
    obs = RecordingObserver()
    result = make_master([(c, 1), (g, 1), (r, 1)], CHAIN, stop_ms=3, observers=[obs]).run()
    assert (c.closed, g.closed, r.closed) == (1, 1, 1)
    assert result.outcome == "failed" and "Gain" in result.error
    assert obs.finished == [result]


# -- 7. Configuration errors ------------------------------------------------------------------------

def two(log=None):
    log = [] if log is None else log
    return Counter("Counter", log), Recorder("Recorder", log)


def test_step_not_a_multiple_of_the_base_step():
    c, r = two()
    with pytest.raises(ConfigError, match="multiple of the base step"):
        make_master([(c, 1), (r, 1.5)], [])
    with pytest.raises(ConfigError, match="multiple of the base step"):
        make_system([(c, 1), (r, 0)], []).check()


def test_duplicate_instance_names():
    log = []
    a, b = Counter("Same", log), Recorder("Same", log)
    with pytest.raises(ConfigError, match="not unique"):
        make_system([(a, 1), (b, 1)], []).check()


@pytest.mark.parametrize("spec, name", [
    ("Nobody.n -> Recorder.u", "Nobody"),
    ("Counter.n -> Nobody.u", "Nobody"),
])
def test_connection_to_an_unknown_instance(spec, name):
    c, r = two()
    with pytest.raises(ConfigError, match=f"no instance named '{name}'"):
        make_master([(c, 1), (r, 1)], [spec])


def test_input_driven_twice():
    c, r = two()
    with pytest.raises(ConfigError, match="Recorder.u is driven twice"):
        make_master([(c, 1), (r, 1)], ["Counter.n -> Recorder.u", "Counter.neg -> Recorder.u"])


def test_unknown_output_or_input_name():
    c, r = two()
    with pytest.raises(ConfigError, match="Counter has no output 'nope'"):
        make_master([(c, 1), (r, 1)], ["Counter.nope -> Recorder.u"])
    with pytest.raises(ConfigError, match="Recorder has no input 'nope'"):
        make_master([(c, 1), (r, 1)], ["Counter.n -> Recorder.nope"])


def test_components_must_match_the_instances():
    c, r = two()
    system = make_system([(c, 1), (r, 1)], [])
    with pytest.raises(ConfigError, match="do not match"):
        Master(system, [r, c])


def test_other_system_checks():
    c, r = two()
    with pytest.raises(ConfigError, match="algorithm"):
        make_system([(c, 1)], [], algorithm="newton").check()
    with pytest.raises(ConfigError, match="stop time"):
        make_system([(c, 1)], [], stop_ms=0).check()
    with pytest.raises(ConfigError, match="base step"):
        make_system([(c, 1)], [], base_ms=0).check()


def test_an_observer_failing_at_finish_does_not_keep_the_others_from_finishing():
    class BrokenAtFinish(RecordingObserver):
        def on_finish(self, result):
            raise RuntimeError("observer bug")

    log = []
    c, g, r, rated = chain(log)
    broken, after = BrokenAtFinish(), RecordingObserver()
    master = make_master(rated, CHAIN, observers=[broken, after])
    with pytest.raises(RuntimeError, match="observer bug"):
        master.run()
    assert len(after.finished) == 1 and after.finished[0].outcome == "complete"
    assert isinstance(master.exception, RuntimeError)
