"""wam.policies.world_action_model.sampling: the control step equals the training clip's block; the cross-step
context cache
equals re-encoding; self-feedback carries one block and refuses partial execution; episodes reset."""

import pytest
import torch
from _wam_helpers import gen, tiny_model

from wam.policies.world_action_model.sampling import ClosedLoopSession, PartialExecutionError, sample_block

pytestmark = pytest.mark.usefixtures("one_thread")
VARIANTS = ["action_only", "alignment", "joint", "self_feedback"]
TASK = "open the middle drawer of the cabinet"


def frame(seed):
    return torch.rand(1, 3, 64, 128, generator=gen(seed)) * 2 - 1


def run(model, n=4, **kw):
    s = ClosedLoopSession(model, steps=3, seed=7, **kw)
    s.reset(TASK)
    return [s.step(frame(i), torch.full((1, 8), 0.1 * i)) for i in range(n)]


@pytest.mark.parametrize("variant", VARIANTS)
def test_cross_step_cache_equals_reencoding_and_recomputation(variant):
    model = tiny_model(variant).eval()  # window 2: from the second query on, two context frames
    cached = run(model)
    reencoded = run(model, context_cache=False)
    recomputed = run(model, context_cache=False, use_cache=False)
    for a, b, c in zip(cached, reencoded, recomputed, strict=True):
        assert a.actions.shape == (1, 6, 7)
        torch.testing.assert_close(a.actions, b.actions, atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(a.actions, c.actions, atol=1e-5, rtol=1e-5)
        assert (a.video is None) == (c.video is None) == (variant in ("action_only", "alignment"))
        if a.video is not None:
            assert a.video.shape == (1, 768, 2, 4, 8)
            torch.testing.assert_close(a.video, c.video, atol=1e-5, rtol=1e-5)


def clip_and_states(model, seed=0):
    cfg = model.config
    g = gen(seed)
    video = torch.rand(1, 3, cfg.video_frames, *cfg.image_size, generator=g) * 2 - 1
    state = torch.rand(1, cfg.n_blocks, cfg.state_dim, generator=g) * 2 - 1
    return video, state


@pytest.mark.parametrize("window", [1, 2, 3])
@pytest.mark.parametrize("variant", VARIANTS)
def test_each_control_step_equals_its_block_of_the_training_clip(variant, window):
    """Teacher forcing asks the inference question: block i of a clip, whose context frames are the
    observations at the queries 0, H, .., i H, gets the same velocities as the i-th control step with
    the cross-step cache (same noisy tokens, same tau). Under self-feedback the fed-back block is the
    ground-truth time block i the training clip holds."""
    model = tiny_model(variant, window=window).eval()
    cfg, n, H, L = model.config, model.config.n_blocks, model.config.action_horizon, 2
    video, state = clip_and_states(model)
    g = gen(1)
    x_a = torch.randn(1, n, H, 7, generator=g)
    tau = torch.tensor([[0.2, 0.5, 0.8]])
    with torch.no_grad():
        text = model.text_states([TASK])
        latents = model.encode_video(video)
        hist = latents[:, :, 1 : 1 + n * L] if cfg.self_feedback else None
        s = cfg.video_shift
        x_v = torch.randn(1, cfg.backbone.in_channels, n * L, 4, 8, generator=g) if cfg.has_video else None
        train = model.prepare_context(
            model.encode_context(video), hist, state, text, model.token_layout("train"), cache=False
        )
        v_v, v_a = model.velocity(train, x_v, x_a, tau if cfg.has_video else None, tau)
        session = ClosedLoopSession(model, seed=0)
        session.reset(TASK)
        for i in range(n):
            if cfg.self_feedback:
                session.set_feedback(hist[:, :, L * i : L * (i + 1)])
            sampler = session.sampler(video[:, :, cfg.frames_per_block * i], state[:, i], step=i * H)
            assert sampler.context.layout.n_ctx == min(i + 1, window)
            xv_i = x_v[:, :, L * i : L * (i + 1)] if sampler.context.layout.has_video else None
            t_i = tau[:, i : i + 1]
            w_v, w_a = model.velocity(
                sampler.context, xv_i, x_a[:, i : i + 1], t_i if xv_i is not None else None, t_i
            )
            torch.testing.assert_close(w_a[:, 0], v_a[:, i], atol=2e-5, rtol=1e-4)
            if w_v is not None:
                torch.testing.assert_close(w_v, v_v[:, :, L * i : L * (i + 1)], atol=2e-5, rtol=1e-4)
        assert s in (0, 1)


def test_the_window_slides_and_resets_at_the_episode_boundary():
    model = tiny_model("joint").eval()  # window 2, H = 6
    s = ClosedLoopSession(model, steps=2, seed=3)
    s.reset(TASK)
    firsts = []
    for i in range(4):
        s.step(frame(i), torch.zeros(1, 8))
        assert sorted(s.frames) == [6 * j for j in range(max(0, i - 1), i + 1)]  # at most W frames kept
        firsts.append(s)
    s.reset(TASK)
    assert s.frames == {} and s.last_step is None
    fresh = ClosedLoopSession(model, steps=2, seed=3)
    fresh.reset(TASK)
    torch.testing.assert_close(
        s.step(frame(9), torch.zeros(1, 8)).actions, fresh.step(frame(9), torch.zeros(1, 8)).actions
    )


def test_partial_execution_keeps_the_chunk_spacing_of_the_context():
    """Queried every 3 steps (half a chunk), a block reads only the frames one whole chunk apart."""
    model = tiny_model("joint").eval()
    s = ClosedLoopSession(model, steps=1, seed=0)
    s.reset(TASK)
    n_ctx = []
    for t in range(0, 15, 3):
        n_ctx.append(s.sampler(frame(t), torch.zeros(1, 8), step=t).context.layout.n_ctx)
    assert n_ctx == [1, 1, 2, 2, 2]  # steps 0, 3 alone; 6 reads 0; 9 reads 3; 12 reads 6
    with pytest.raises(ValueError, match="control step 12 after step 12"):
        s.sampler(frame(0), torch.zeros(1, 8), step=12)


def test_self_feedback_refuses_partial_execution():
    model = tiny_model("self_feedback").eval()
    s = ClosedLoopSession(model, steps=1)
    s.reset(TASK)
    s.step(frame(0), torch.zeros(1, 8), step=0)
    s.step(frame(1), torch.zeros(1, 8), step=6)
    with pytest.raises(PartialExecutionError, match="queried at control step 9, 3 steps after .* 6-action"):
        s.step(frame(2), torch.zeros(1, 8), step=9)
    s.reset(TASK)
    s.step(frame(0), torch.zeros(1, 8), step=0)  # a new episode starts over


def test_self_feedback_carries_only_the_newest_block_and_resets():
    model = tiny_model("self_feedback").eval()
    s = ClosedLoopSession(model, steps=2, seed=3)
    s.reset("turn on the stove")
    assert s.feedback is None
    first = s.step(frame(0), torch.zeros(1, 8))
    assert torch.equal(s.feedback, first.video)  # the block just generated is the next step's context
    second = s.step(frame(1), torch.zeros(1, 8))
    assert torch.equal(s.feedback, second.video) and not torch.equal(second.video, first.video)
    s.reset("turn on the stove")
    assert s.feedback is None and s.frames == {}
    torch.testing.assert_close(s.step(frame(0), torch.zeros(1, 8)).actions, first.actions)


def test_the_fed_back_block_reaches_the_action():
    model = tiny_model("self_feedback").eval()
    outs = []
    for bump in (0.0, 1.0):
        s = ClosedLoopSession(model, steps=2, seed=3)
        s.reset(TASK)
        first = s.step(frame(0), torch.zeros(1, 8))
        s.set_feedback(first.video + bump)
        outs.append(s.step(frame(1), torch.zeros(1, 8)).actions)
    assert not torch.allclose(outs[0], outs[1])


def test_still_feedback_never_reads_the_forecast():
    """feedback="still": every query feeds the present observation's still block, never the block generated
    at the previous query, so the second query's actions differ from the forecast mode's."""
    model = tiny_model("self_feedback").eval()
    still = ClosedLoopSession(model, steps=2, seed=3, feedback="still")
    still.reset(TASK)
    still.step(frame(0), torch.zeros(1, 8))
    sampler = still.sampler(frame(1), torch.zeros(1, 8))
    torch.testing.assert_close(still.feedback, model.still_block(frame(1)))
    a_still = sample_block(sampler).actions
    forecast = ClosedLoopSession(model, steps=2, seed=3)
    forecast.reset(TASK)
    forecast.step(frame(0), torch.zeros(1, 8))
    a_forecast = forecast.step(frame(1), torch.zeros(1, 8)).actions
    assert not torch.allclose(a_still, a_forecast)
    with pytest.raises(ValueError, match="feedback='none'"):
        ClosedLoopSession(model, feedback="none")


@pytest.mark.parametrize("variant", ["joint", "self_feedback"])
def test_an_externally_integrated_sampler_equals_step(variant):
    """sample_block(sampler(...)) is step(); the video block it leaves is fed back at the next query."""
    model = tiny_model(variant).eval()
    a, b = ClosedLoopSession(model, steps=3, seed=5), ClosedLoopSession(model, steps=3, seed=5)
    a.reset(TASK)
    b.reset(TASK)
    for i in range(3):
        ref = a.step(frame(i), torch.zeros(1, 8))
        with torch.no_grad():
            got = sample_block(b.sampler(frame(i), torch.zeros(1, 8)))
        torch.testing.assert_close(got.actions, ref.actions, atol=0, rtol=0)
        torch.testing.assert_close(got.video, ref.video, atol=0, rtol=0)


def test_sampler_velocity_is_differentiable_and_moves_forward_only():
    model = tiny_model("joint").eval()
    s = ClosedLoopSession(model, steps=2, seed=0)
    s.reset(TASK)
    sampler = s.sampler(frame(0), torch.zeros(1, 8))
    x = sampler.noise().requires_grad_(True)
    (g,) = torch.autograd.grad(sampler.velocity(x, 0.0).square().sum(), x)
    assert g.shape == x.shape and bool(g.abs().sum() > 0)
    sampler.velocity(x.detach(), 0.5)
    with pytest.raises(ValueError, match="only moves forward"):
        sampler.velocity(x.detach(), 0.25)
    fresh = s.sampler(frame(1), torch.zeros(1, 8))
    with pytest.raises(ValueError, match="start the integration"):
        fresh.velocity(x.detach(), 0.5)


def test_session_checks_its_inputs():
    model = tiny_model("joint").eval()
    s = ClosedLoopSession(model, steps=1)
    with pytest.raises(RuntimeError, match="reset"):
        s.step(frame(0), torch.zeros(1, 8))
    s.reset("x")
    with pytest.raises(ValueError, match=r"frame has shape \(1, 3, 32, 32\); expected \(B, 3, 64, 128\)"):
        s.step(torch.zeros(1, 3, 32, 32), torch.zeros(1, 8))
    with pytest.raises(ValueError, match=r"state has shape \(1, 7\); expected \(1, 8\)"):
        s.step(frame(0), torch.zeros(1, 7))
    with pytest.raises(ValueError, match="context_cache=True needs use_cache=True"):
        ClosedLoopSession(model, use_cache=False)


def test_alignment_actions_do_not_depend_on_generating_the_video():
    model = tiny_model("alignment").eval()
    without, with_video = run(model), run(model, with_video=True)
    assert with_video[0].video is not None
    for a, b in zip(without, with_video, strict=True):
        torch.testing.assert_close(a.actions, b.actions, atol=1e-6, rtol=0)


def test_inference_condition_hook_reaches_the_state_token():
    model = tiny_model("joint").eval()
    plain = run(model, n=1)[0]
    s = ClosedLoopSession(model, steps=3, seed=7)
    s.reset(TASK)
    s.condition = torch.randn(1, model.config.backbone.inner_dim, generator=gen(0))
    conditioned = s.step(frame(0), torch.zeros(1, 8))
    assert not torch.allclose(plain.actions, conditioned.actions)
