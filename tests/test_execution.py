"""wam.core.execution: every execution policy on a scripted chunk stream, through the runner's LatencyLoop.

Chunk q (queries numbered in order) holds the value ``(100 q + i) / 1e4`` at position i in action
dimension 0, so every executed action names the chunk and position it came from. ``H`` below is a
hold (zero motion, gripper kept).
"""

import numpy as np
import pytest
from _execution_helpers import H, Scripted, obs_at, value

from eval.latency import Latency, LatencyLoop
from wam.core.execution import (
    EXECUTION_POLICIES,
    ChunkSmoothing,
    Decoupled,
    ExecutionConfigError,
    NaiveAsync,
    Sync,
    SyncDiscard,
    TemporalEnsemble,
    canonical_spec,
    check_execution,
    make_execution,
)


def drive(spec: str, horizon: int, delay: int, steps: int, policy=None):
    """(query steps, sources, actions) of ``steps`` control steps under ``spec`` and a fixed delay."""
    policy = policy or Scripted(horizon)
    ex = make_execution(spec)
    check_execution(ex, policy, delay)
    loop = LatencyLoop(ex, policy, Latency(delay=delay))
    sources, actions = [], []
    for t in range(steps):
        actions.append(loop.step(t, obs_at(t)))
        sources.append(None if loop.source == (-1, -1) else loop.source)
    return loop.query_steps, sources, np.array(actions)


@pytest.mark.parametrize(
    "spec, h, d, queries, sources",
    [
        ("sync", 4, 0, [0, 4, 8], [(0, 0), (0, 1), (0, 2), (0, 3), (1, 0), (1, 1), (1, 2), (1, 3), (2, 0)]),
        ("sync:2", 5, 0, [0, 2, 4], [(0, 0), (0, 1), (1, 0), (1, 1), (2, 0)]),
        ("sync:execute=2", 4, 1, [0, 3, 6], [H, (0, 0), (0, 1), H, (1, 0), (1, 1), H, (2, 0)]),
        ("sync_discard:execute=2", 4, 1, [0, 3, 6], [H, (0, 1), (0, 2), H, (1, 1), (1, 2), H, (2, 1)]),
        ("sync_discard", 4, 2, [0, 4], [H, H, (0, 2), (0, 3), H, H, (1, 2)]),
        (
            "naive_async:execute=2",
            5,
            1,
            [0, 3, 5, 7],
            [H, (0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 1), (2, 2), (3, 1)],
        ),
        (  # s = d and s + d = H: the edges of [d, H - d]
            "naive_async:execute=3",
            6,
            3,
            [0, 6, 9, 12],
            [H, H, H, (0, 0), (0, 1), (0, 2), (0, 3), (0, 4), (0, 5), (1, 3), (1, 4), (1, 5), (2, 3)],
        ),
        ("naive_async:execute=3", 6, 0, [0, 3, 6], [(0, 0), (0, 1), (0, 2), (1, 0), (1, 1), (1, 2), (2, 0)]),
        (
            "decoupled:offset=2,count=3",
            8,
            0,
            [0, 3, 6],
            [(0, 2), (0, 3), (0, 4), (1, 2), (1, 3), (1, 4), (2, 2)],
        ),
        ("decoupled:offset=oft,count=2", 8, 0, [0, 2, 4], [(0, 6), (0, 7), (1, 6), (1, 7), (2, 6)]),
        ("decoupled:offset=act,count=2", 8, 0, [0, 2], [(0, 0), (0, 1), (1, 0), (1, 1)]),
        ("decoupled:offset=1,count=2", 4, 1, [0, 3, 6], [H, (0, 1), (0, 2), H, (1, 1), (1, 2), H]),
        ("temporal_ensemble", 3, 0, [0, 1, 2, 3], [(0, 0), (1, 0), (2, 0), (3, 0)]),
        ("temporal_ensemble", 3, 1, [0, 1, 2, 3, 4], [H, (0, 0), (1, 1), (2, 1), (3, 1)]),
    ],
)
def test_which_position_of_which_chunk_runs(spec, h, d, queries, sources):
    q, src, acts = drive(spec, h, d, len(sources))
    assert src == sources
    assert q == queries[: len(q)] and len(q) == len(queries)
    for (cid, i), a in zip([s or (-1, -1) for s in src], acts, strict=True):
        if cid >= 0 and not spec.startswith("temporal"):
            assert a[0] == pytest.approx(value(cid, i))  # the action is exactly that chunk position


def test_holds_are_zero_motion_and_keep_the_gripper():
    _, src, acts = drive("sync:execute=2", 4, 1, 5)
    assert src[0] is None and np.all(acts[0] == [0, 0, 0, 0, 0, 0, -1])  # episode start: open (settle)
    assert src[3] is None and np.all(acts[3][:6] == 0) and acts[3][6] == acts[2][6] == -1.0
    _, src, acts = drive("sync:execute=1", 2, 1, 5)
    # chunk 1 closed the gripper: the hold keeps it closed
    assert src[3] == (1, 0) and src[4] is None and acts[4][6] == 1.0


def test_rtc_runs_on_the_naive_async_timeline():
    from eval.toy_flow import ChunkFlowPolicy

    def mean(obs):
        return np.full((6, 7), 0.1 * (obs.step % 5), np.float32)

    a = drive("naive_async:execute=2", 6, 2, 14, ChunkFlowPolicy(mean, 6, sigma=0.1))
    b = drive("rtc:execute=2", 6, 2, 14, ChunkFlowPolicy(mean, 6, sigma=0.1))
    assert a[0] == b[0] and a[1] == b[1]
    assert not np.allclose(a[2], b[2])  # same positions, different (guided) values


def test_temporal_ensemble_weights_oldest_first():
    m = float(np.log(2.0))  # weights 1, 1/2, 1/4 from the oldest
    _, src, acts = drive(f"temporal_ensemble:m={m}", 3, 0, 4)
    # step 2: chunk 0 position 2, chunk 1 position 1, chunk 2 position 0
    vals = np.array([value(0, 2), value(1, 1), value(2, 0)])
    assert acts[2][0] == pytest.approx(float(vals @ [1, 0.5, 0.25] / 1.75), rel=1e-5)
    _, _, plain = drive("temporal_ensemble:m=0", 3, 0, 4)
    assert plain[2][0] == pytest.approx(float(vals.mean()), rel=1e-5)
    assert plain[0][0] == pytest.approx(value(0, 0))  # one chunk covers step 0: itself


def test_temporal_ensemble_under_delay_uses_only_arrived_chunks():
    _, src, acts = drive("temporal_ensemble:m=0", 3, 1, 5)
    # step 3: chunk 0 (origin 1, position 2), chunk 1 (queried 1, position 2), chunk 2 (queried 2, position 1)
    assert acts[3][0] == pytest.approx(np.mean([value(0, 2), value(1, 2), value(2, 1)]), rel=1e-5)
    # step 4: chunk 0 is used up; chunk 1 (queried 1) too; chunk 2 position 2, chunk 3 position 1
    assert acts[4][0] == pytest.approx(np.mean([value(2, 2), value(3, 1)]), rel=1e-5)


def test_chunk_smoothing_drops_pads_and_blends():
    # H=6, s=2, d=1, overlap=3. Chunk 0 (queried 0) arrives at 1: nothing to blend, runs from position 0.
    # Query 1 at step 2 (2 steps after query 0); at its arrival (step 3) one action (step 2) ran since:
    # drop 1, new = chunk1[1:6] (5); old remainder = chunk0[2:6] (4, >= overlap, no padding);
    # blend over L = 4 with w = 1/5 .. 4/5, then chunk1[5].
    q, src, acts = drive("chunk_smoothing:execute=2,overlap=3,blend=interior,count=query", 6, 1, 6)
    assert q == [0, 2, 4]
    assert src[:3] == [None, (0, 0), (0, 1)]
    for t, (old_i, new_i, w) in zip((3, 4), ((2, 1, 1 / 5), (3, 2, 2 / 5)), strict=True):
        assert src[t] == (1, new_i)
        assert acts[t][0] == pytest.approx((1 - w) * value(0, old_i) + w * value(1, new_i), rel=1e-5)
    # padding: with s = H - d the old buffer is empty on arrival, so it is padded with its last action
    q, src, acts = drive("chunk_smoothing:execute=3,overlap=2,blend=interior,count=query", 4, 1, 8)
    # chunk 0 arrives at 1 (positions 0-3 at steps 1-4); query 1 at 3; arrives 4 after one pop (step 3):
    # drop 1; old = [chunk0[3]] padded to 2 with chunk0[3]; new = chunk1[1:4]; blend L=2 (w 1/3, 2/3)
    assert q[:2] == [0, 3]
    assert acts[4][0] == pytest.approx((2 / 3) * value(0, 3) + (1 / 3) * value(1, 1), rel=1e-5)
    assert acts[5][0] == pytest.approx((1 / 3) * value(0, 3) + (2 / 3) * value(1, 2), rel=1e-5)
    assert acts[6][0] == pytest.approx(value(1, 3))


def test_chunk_smoothing_follows_the_reference_buffer():
    # [kai0]: old weighted linspace(1, 0, L), padding to 8 (the defaults), the drop counted from the last
    # integration (count=integration). H=8, s=5, d=1. Chunk 0 arrives at 1 (positions 0-7 at steps 1-8).
    # Query 1 at step 5, arrives at 6: since the last integration (step 1) five actions ran (steps 1-5):
    # drop 5 (count=query, the default: 1); new = chunk1[5:8] (3); old = chunk0[5:8] (3) padded to 8 with
    # chunk0[7]; L = 3, w = 0, 1/2, 1.
    q, src, acts = drive("chunk_smoothing:execute=5,count=integration", 8, 1, 9)
    assert q[:2] == [0, 5]
    for t, w in zip((6, 7, 8), (0, 0.5, 1), strict=True):
        assert src[t] == (1, t - 1)
        assert acts[t][0] == pytest.approx((1 - w) * value(0, t - 1) + w * value(1, t - 1), rel=1e-5)
    # the gripper (chunk 0 open -1, chunk 1 closed +1) switches at the overlap's middle, never half-closed
    assert [float(acts[t][6]) for t in (6, 7, 8)] == [-1.0, 1.0, 1.0]
    _, src_q, _ = drive("chunk_smoothing:execute=5", 8, 1, 9)
    assert src_q[6] == (1, 1)  # counted from the query (default): only the step in flight is dropped
    _, _, interior = drive("chunk_smoothing:execute=5,blend=interior,count=integration", 8, 1, 9)
    assert {float(a[6]) for a in interior if a is not None} <= {-1.0, 1.0}


def test_chunk_smoothing_refuses_an_unknown_blend_or_count():
    with pytest.raises(ExecutionConfigError, match="blend='cosine'; choose from"):
        make_execution("chunk_smoothing:blend=cosine")
    with pytest.raises(ExecutionConfigError, match="count='chunk'; choose from"):
        make_execution("chunk_smoothing:count=chunk")


def test_chunk_smoothing_caps_the_drop_at_d_max():
    q, src, acts = drive("chunk_smoothing:execute=2,overlap=0,d_max=0", 6, 2, 6)
    # nothing dropped: chunk 1 (queried 2, arrives 4) starts at position 0 of the blend
    assert src[4] == (1, 0)


def test_reset_forgets_the_chunks():
    ex = make_execution("naive_async:execute=2")
    pol = Scripted(4)
    check_execution(ex, pol, 1)
    loop = LatencyLoop(ex, pol, Latency(delay=1))
    for t in range(5):
        loop.step(t, obs_at(t))
    loop.reset()
    assert loop.query_steps == [] and not loop.in_flight
    loop.step(0, obs_at(0))
    assert loop.query_steps == [0] and loop.source == (-1, -1)  # a fresh episode: hold while in flight


# ---------------------------------------------------------------- specs and bad input
def test_specs_parse_to_canonical_spellings():
    assert make_execution("sync").describe() == {"name": "sync", "execute": None}
    assert canonical_spec("sync:8") == canonical_spec("sync:execute=8") == "sync:execute=8"
    assert canonical_spec("rtc:beta=5,schedule=exp") == "rtc"
    assert canonical_spec("RTC:schedule=zeros,execute=4") == "rtc:execute=4,schedule=zeros"
    assert isinstance(make_execution("decoupled:offset=oft,count=3"), Decoupled)
    assert set(EXECUTION_POLICIES) == {
        "sync",
        "sync_discard",
        "naive_async",
        "rtc",
        "rtc_trained",
        "legato",
        "acr",
        "vlash",
        "temporal_ensemble",
        "chunk_smoothing",
        "decoupled",
        "prefix_async",
    }
    assert isinstance(make_execution("sync"), Sync)
    assert isinstance(make_execution("sync_discard"), SyncDiscard)
    assert isinstance(make_execution("naive_async"), NaiveAsync)
    assert isinstance(make_execution("temporal_ensemble"), TemporalEnsemble)
    assert isinstance(make_execution("chunk_smoothing"), ChunkSmoothing)


@pytest.mark.parametrize(
    "spec, h, d, match",
    [
        ("sync", 4, 4, r"delay d=4 >= chunk horizon H=4"),
        ("naive_async:execute=1", 8, 2, r"execute=1 outside \[2, 6\]"),
        ("naive_async:execute=7", 8, 2, r"execute=7 outside \[2, 6\]"),
        ("rtc:execute=5", 8, 4, r"execute=5 outside \[4, 4\]"),
        ("chunk_smoothing:execute=6", 8, 3, r"execute=6 outside \[3, 5\]"),
        ("sync_discard:execute=4", 5, 2, r"execute=4 outside \[1, 3\]"),
        ("sync:execute=5", 4, 0, r"execute=5 outside \[1, 4\]"),
        ("decoupled:offset=6,count=3", 8, 0, r"offset k=6 \+ count e=3 > H=8"),
        ("decoupled:offset=oft,count=9", 8, 0, r"count=9 outside \[1, 8\]"),
        ("decoupled:count=0", 8, 0, r"count=0 outside"),
    ],
)
def test_out_of_range_parameters_are_named(spec, h, d, match):
    with pytest.raises(ExecutionConfigError, match=match):
        check_execution(make_execution(spec), Scripted(h), d)


def test_bad_specs_are_named():
    with pytest.raises(ExecutionConfigError, match="unknown execution policy 'rtx'.*known: sync, sync_disc"):
        make_execution("rtx")
    with pytest.raises(ExecutionConfigError, match=r"rtc: unknown key\(s\) \['betta'\]; known: \['beta'"):
        make_execution("rtc:betta=3")
    with pytest.raises(ExecutionConfigError, match="execute='x' is not a valid int"):
        make_execution("sync:x")
    with pytest.raises(ExecutionConfigError, match="'execute' is not key=value"):
        make_execution("naive_async:execute")
    with pytest.raises(ExecutionConfigError, match="schedule='cubic' is not one of"):
        make_execution("rtc:schedule=cubic")
    with pytest.raises(ExecutionConfigError, match="offset='late'"):
        make_execution("decoupled:offset=late")
    with pytest.raises(ExecutionConfigError, match="given twice"):
        make_execution("rtc:beta=1,beta=2")


def test_rtc_needs_a_velocity_function():
    with pytest.raises(ExecutionConfigError, match="rtc on Scripted: .*has none \\(no flow_sampler"):
        check_execution(make_execution("rtc:execute=2"), Scripted(8), 2)


def test_policies_that_require_whole_chunks():
    class SelfFeedback(Scripted):
        requires_whole_chunks = True

    pol = SelfFeedback(8)
    for ok in ("sync", "sync:execute=8", "naive_async:execute=8", "decoupled:offset=0,count=8"):
        check_execution(make_execution(ok), pol, 0)
    for bad, d, s in (
        ("sync:execute=4", 0, 0),
        ("sync", 1, 0),
        ("sync", 0, 2),
        ("naive_async:execute=4", 2, 0),
        ("temporal_ensemble", 0, 0),
        ("chunk_smoothing:execute=8", 0, 0),
        ("decoupled:offset=1,count=7", 0, 0),
    ):
        with pytest.raises(ExecutionConfigError, match="requires whole chunks"):
            check_execution(make_execution(bad), pol, d, staleness=s)
    with pytest.raises(ExecutionConfigError, match="measured latency"):
        check_execution(make_execution("sync"), pol, 1, measured=True)


def test_the_first_chunk_is_validated_again_with_its_real_length():
    pol = Scripted(3, declare=False)
    ex = make_execution("sync")
    check_execution(ex, pol, 3)  # nothing declared: cannot know yet
    loop = LatencyLoop(ex, pol, Latency(delay=3))
    with pytest.raises(ExecutionConfigError, match="delay d=3 >= chunk horizon H=3"):
        loop.step(0, obs_at(0))
    liar = Scripted(4)
    liar.horizon = 6
    ex = make_execution("sync")
    check_execution(ex, liar, 0)
    with pytest.raises(ExecutionConfigError, match="declares horizon 6 but returned a chunk of 4"):
        LatencyLoop(ex, liar).step(0, obs_at(0))


# ---------------------------------------------------------------- the contract of every registered scheme
class FlowScripted(Scripted):
    """:class:`Scripted` with a velocity function: the exact flow toward the scripted chunk (sigma 0)."""

    fingerprint = "sha256:flow-scripted"  # what a router trained for this policy names (acr)

    def flow_sampler(self, obs):
        import torch

        from eval.toy_flow import GaussianChunkSampler

        noise = torch.Generator().manual_seed(self.n)  # seeded per query: runs repeat exactly
        return GaussianChunkSampler(Scripted.infer(self, obs), sigma=0.0, steps=4, generator=noise)

    def infer(self, obs):
        from wam.core.policy_interface import sample_flow

        return sample_flow(self.flow_sampler(obs))


class PrefixScripted(FlowScripted):
    """:class:`FlowScripted` that also continues a committed prefix: D = 2, k = 2 as ACTSmooth does, and
    D = 2 as a flow policy trained for real-time chunking (its chunk starts with the committed actions) and
    D = 2 as one trained for VLASH."""

    max_delay, past_prefix, trained_max_delay, trained_max_ramp, vlash_max_offset = 2, 2, 2, 2, 2

    def infer_continuation(self, obs, past, future):
        assert len(past) <= 2 and 1 <= len(future) <= 2
        return Scripted.infer(self, obs)

    def infer_ahead(self, obs, committed):
        assert len(committed) <= 2
        return Scripted.infer(self, obs)

    def infer_prefixed(self, obs, committed, known=None, ramp=0, sampler=None):
        assert len(committed) <= 2 and ramp <= 2
        chunk = Scripted.infer(self, obs)
        chunk[: len(committed)] = committed
        return chunk


def default_spec(name: str, d: int, folder) -> str:
    """The scheme at its defaults; ``acr`` with a tiny router made (in name) for :class:`FlowScripted`."""
    if name != "acr":
        return name
    from wam.policies.continuation_router.tiny import write_tiny_checkpoint

    router = folder / f"router_d{d}"
    write_tiny_checkpoint(
        router, feature_dim=7, base_delay=d, base_execution="rtc", base_fingerprint=FlowScripted.fingerprint
    )
    return f"acr:router={router}"


@pytest.mark.parametrize("name", sorted(EXECUTION_POLICIES))
@pytest.mark.parametrize("d", [0, 2])
def test_every_registered_scheme_keeps_the_contract(name, d, tmp_path):
    """Every entry of the registry, at its defaults: its spec round-trips, its help line and latency-study
    rows build, and over 40 steps every action is a finite (7,) command that names its source (a hold, or a
    position of a chunk that has arrived), and a second run repeats the first exactly."""
    from wam.core.execution import execution_help, latency_study_rows

    cls = EXECUTION_POLICIES[name]
    spec = default_spec(name, d, tmp_path)
    assert make_execution(canonical_spec(spec)).spec() == canonical_spec(spec) and cls.summary()
    assert name in execution_help()
    make = PrefixScripted if cls.requires else FlowScripted
    for label, template in cls.latency_rows().items():
        assert latency_study_rows()[label] == template
        check_execution(make_execution(template.format(s=4)), make(8), 2)
    runs = []
    for _ in range(2):
        ex, policy = make_execution(spec), make(8)
        check_execution(ex, policy, d)
        loop = LatencyLoop(ex, policy, Latency(delay=d))
        steps = []
        for t in range(40):
            action = loop.step(t, obs_at(t))
            assert action.shape == (7,) and np.isfinite(action).all() and np.abs(action).max() <= 1.0
            q, i = loop.source
            if (q, i) == (-1, -1):
                assert not action[:6].any()  # a hold is zero motion
            else:
                assert 0 <= i < 8 and q < len(loop.query_steps) and loop.query_steps[q] + d <= t
            steps.append((loop.source, action.copy()))
        assert loop.query_steps[0] == 0 and len(loop.query_steps) >= 40 // (8 + d)  # it keeps querying
        runs.append(steps)
        ex.reset()
    assert [s for s, _ in runs[0]] == [s for s, _ in runs[1]]
    np.testing.assert_array_equal(np.array([a for _, a in runs[0]]), np.array([a for _, a in runs[1]]))
