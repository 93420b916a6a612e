"""eval.latency: delays from milliseconds and from measured calls, and stale perception (no simulator)."""

import numpy as np
import pytest

from eval.latency import Latency, LatencyLoop, PolicyOutputError, check_chunk, steps_for_ms
from wam.core.execution import NaiveAsync, check_execution, make_execution
from wam.core.policy_interface import Observation


def test_milliseconds_to_control_steps():
    assert [steps_for_ms(v) for v in (0, 1, 50, 51, 100, 150, 151, 400)] == [0, 1, 1, 2, 2, 3, 4, 8]
    assert Latency.from_options(latency_ms=120) == Latency("fixed", 3, 120.0)
    assert Latency.from_options(delay=4).delay == 4 and Latency.from_options().delay == 0
    m = Latency.from_options(latency="measured")
    assert m.measured and m.planning_delay == 1
    assert [m.steps(s) for s in (0.0001, 0.05, 0.0501, 0.3)] == [1, 1, 2, 6]
    assert Latency("fixed", 3).steps(10.0) == 3  # a fixed delay ignores the wall clock


def test_conflicting_or_bad_latency_options_are_named():
    with pytest.raises(ValueError, match="at most one of --delay, --latency-ms, --latency; got --delay and"):
        Latency.from_options(delay=2, latency_ms=100)
    with pytest.raises(ValueError, match="expected 'measured'"):
        Latency.from_options(latency="sometimes")
    with pytest.raises(ValueError, match="latency_ms must be finite and >= 0"):
        Latency.from_options(latency_ms=-5)
    with pytest.raises(ValueError, match="delay must be >= 0"):
        Latency("fixed", -1)
    with pytest.raises(ValueError, match="staleness must be >= 0"):
        LatencyLoop(make_execution("sync"), None, staleness=-1)


class Counter:
    horizon = 6

    def __init__(self):
        self.seen: list[Observation] = []

    def reset(self, task):
        pass

    def infer(self, obs):
        self.seen.append(obs)
        c = np.zeros((6, 7), np.float32)
        c[:, 0] = len(self.seen) / 100
        return c


class SpyAsync(NaiveAsync):
    """Naive async that records the expected delay it is given before each query."""

    def _produce(self, policy, obs, step, delay):
        self.expected = [*getattr(self, "expected", []), delay]
        return super()._produce(policy, obs, step, delay)


def obs_at(t, env_state=True):
    return Observation(
        images={"agentview": np.full((2, 2, 3), t, np.uint8), "wrist": np.full((2, 2, 3), 100 + t, np.uint8)},
        state=np.full(8, t, np.float32),
        task="t",
        step=t,
        environment_state=np.full((3, 4), t, np.float32) if env_state else None,
        environment_objects=("a", "b", "c"),
    )


def test_measured_latency_converts_each_call_and_plans_with_the_previous_one():
    durations = iter([0.01, 0.12, 0.03, 0.2, 0.01, 0.01, 0.01, 0.01])  # s per call -> d = 1, 3, 1, 4, ...
    now = [0.0]

    def clock():  # two readings per call (start, end); the end adds that call's duration
        now[0] += next(durations) if clock.started else 0.0
        clock.started = not clock.started
        return now[0]

    clock.started = False
    ex = SpyAsync(execute=2)
    policy = Counter()
    check_execution(ex, policy, 1, measured=True)
    loop = LatencyLoop(ex, policy, Latency("measured"), clock=clock)
    sources = []
    for t in range(14):
        loop.step(t, obs_at(t))
        sources.append(loop.source)
    assert loop.delays == [1, 3, 1, 4, 1]
    assert ex.expected == [0, 1, 3, 1, 4]  # the previous call's measured delay (0 before the first)
    # chunk 0 (queried 0) lands at 1 and runs from position 0; chunk 1 is queried at 3 (origin 1 + s),
    # lands at 6 at position 3; chunk 2 was due at 5 but waits for the one in flight (queried 6, lands 7
    # at position 1); chunk 3 (queried 8) takes 4 steps, chunk 2 covers them (positions 2-5)
    assert loop.query_steps == [0, 3, 6, 8, 12]
    assert sources[:9] == [(-1, -1), (0, 0), (0, 1), (0, 2), (0, 3), (0, 4), (1, 3), (2, 1), (2, 2)]
    assert sources[11:] == [(2, 5), (3, 4), (4, 1)]
    summary = loop.summary()
    assert summary["delay_max"] == 4 and summary["infer_ms_p50"] > 0


def test_staleness_delivers_old_images_and_environment_state_with_current_state():
    policy = Counter()
    ex = make_execution("sync:execute=1")
    check_execution(ex, policy, 0, staleness=2)
    loop = LatencyLoop(ex, policy, staleness=2, cameras=("agentview",))
    for t in range(6):
        loop.step(t, obs_at(t))
    for t, seen in enumerate(policy.seen):
        old = max(t - 2, 0)  # before the episode start the first frame repeats
        assert set(seen.images) == {"agentview"}  # only the cameras the policy asked for
        assert np.all(seen.images["agentview"] == old)
        assert np.all(seen.environment_state == old) and seen.environment_objects == ("a", "b", "c")
        assert np.all(seen.state == t) and seen.step == t  # proprioception is current


def test_no_staleness_passes_the_observation_through():
    policy = Counter()
    loop = LatencyLoop(make_execution("sync:execute=1"), policy)
    for t in range(3):
        loop.step(t, obs_at(t, env_state=False))
    assert [int(s.images["wrist"][0, 0, 0]) for s in policy.seen] == [100, 101, 102]
    assert all(s.environment_state is None for s in policy.seen)


def test_policy_output_is_checked():
    with pytest.raises(PolicyOutputError, match=r"step 3: policy returned shape \(7,\), expected \(H, 7\)"):
        check_chunk(np.zeros(7), 3)
    bad = np.zeros((2, 7))
    bad[1, 4] = 1.5
    with pytest.raises(PolicyOutputError, match=r"out of range \[-1, 1\]: chunk\[1, 4\] = 1.5"):
        check_chunk(bad, 0)
