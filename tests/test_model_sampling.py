"""wam.models.sampling: cached inference equals uncached; self-feedback carries one block; episodes reset."""

import pytest
import torch
from _model_helpers import tiny_model

from wam.models.sampling import ClosedLoopSession

VARIANTS = ["action_only", "alignment", "joint", "self_feedback"]


def frame(seed):
    return torch.rand(1, 3, 64, 128, generator=torch.Generator().manual_seed(seed)) * 2 - 1


def run(model, use_cache, steps=3, n=3, **kw):
    s = ClosedLoopSession(model, steps=steps, seed=7, use_cache=use_cache, **kw)
    s.reset("open the middle drawer of the cabinet")
    return [s.step(frame(i), torch.full((1, 8), 0.1 * i)) for i in range(n)]


@pytest.mark.parametrize("variant", VARIANTS)
def test_cached_inference_equals_uncached(variant):
    model = tiny_model(variant).eval()
    cached, full = run(model, True), run(model, False)
    for a, b in zip(cached, full, strict=True):
        assert a.actions.shape == (1, 6, 7)
        torch.testing.assert_close(a.actions, b.actions, atol=1e-5, rtol=1e-5)
        assert (a.video is None) == (b.video is None) == (variant in ("action_only", "alignment"))
        if a.video is not None:
            assert a.video.shape == (1, 768, 2, 4, 8)
            torch.testing.assert_close(a.video, b.video, atol=1e-5, rtol=1e-5)


def test_alignment_actions_do_not_depend_on_generating_the_video():
    model = tiny_model("alignment").eval()
    without, with_video = run(model, True), run(model, True, with_video=True)
    assert with_video[0].video is not None
    for a, b in zip(without, with_video, strict=True):
        torch.testing.assert_close(a.actions, b.actions, atol=1e-6, rtol=0)


def test_self_feedback_carries_only_the_newest_block_and_resets():
    model = tiny_model("self_feedback").eval()
    s = ClosedLoopSession(model, steps=2, seed=3)
    s.reset("turn on the stove")
    assert s.feedback is None
    first = s.step(frame(0), torch.zeros(1, 8))
    assert torch.equal(s.feedback, first.video)  # the block just generated is the next step's context
    second = s.step(frame(1), torch.zeros(1, 8))
    assert torch.equal(s.feedback, second.video) and not torch.equal(second.video, first.video)
    s.feedback = s.feedback + 1.0  # the action reads the fed-back block
    changed = s.step(frame(2), torch.zeros(1, 8))
    s.feedback = second.video
    again = s.step(frame(2), torch.zeros(1, 8))
    assert not torch.allclose(changed.actions, again.actions)
    s.reset("turn on the stove")
    assert s.feedback is None
    torch.testing.assert_close(s.step(frame(0), torch.zeros(1, 8)).actions, first.actions)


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


def test_inference_condition_hook_reaches_the_state_token():
    model = tiny_model("joint").eval()
    plain = run(model, True, n=1)[0]
    s = ClosedLoopSession(model, steps=3, seed=7)
    s.reset("open the middle drawer of the cabinet")
    s.condition = torch.randn(1, model.config.backbone.inner_dim, generator=torch.Generator().manual_seed(0))
    conditioned = s.step(frame(0), torch.zeros(1, 8))
    assert not torch.allclose(plain.actions, conditioned.actions)
