"""Weight searches on the fixed validation objective (wam/merge/search.py).

Family: three candidates fine-tuned from one base on three tasks, and one fine-tuned hard on a
fourth task absent from the held-out data (a poor candidate to leave out).
"""

import numpy as np
import pytest
import torch
from _merge_helpers import TinyFlowPolicy, as_batches, cached_family, one_thread

from wam.merge import search
from wam.merge.candidates import Candidates, MergeInputError
from wam.merge.objective import ValidationObjective


@pytest.fixture(scope="module")
def scorer():
    folders, held_out = cached_family(3, off_task=1)
    model = TinyFlowPolicy.from_pretrained(folders[0])
    with one_thread():
        yield search.MergeScorer(Candidates(folders), model, ValidationObjective(as_batches(held_out, 64)))


@pytest.fixture(scope="module")
def results(scorer):
    with one_thread():
        return {
            "average": search.average(4, scorer),
            "inverse-loss": search.inverse_loss(scorer),
            "greedy": search.greedy(scorer),
            "gradient": search.gradient(scorer),
            "manual": search.manual([0.1, 0.2, 0.3, 0.4], scorer),
        }


def test_every_method_returns_weights_on_the_simplex_and_scores_them(results, scorer):
    for name, r in results.items():
        w = np.asarray(r.weights)
        assert w.shape == (4,) and (w >= 0).all() and abs(w.sum() - 1) < 1e-12, name
        assert r.merged_loss == scorer(w), name  # the reported loss is the loss of those weights
        assert r.candidate_losses == scorer.candidate_losses()


def test_greedy_never_worse_than_the_best_single_candidate_and_drops_the_poor_one(results):
    r = results["greedy"]
    assert r.merged_loss <= min(r.candidate_losses)
    assert r.merged_loss < min(r.candidate_losses) - 0.1  # merging helps a lot here
    assert r.weights[3] == 0.0
    assert r.trace[0]["members"] == [int(np.argmin(r.candidate_losses))]
    accepted = [t for t in r.trace if t["accepted"]]
    steps = [a["loss"] for a in accepted]
    assert steps == sorted(steps, reverse=True) and len(set(steps)) == len(steps)  # each step lowers it
    nonzero = np.flatnonzero(r.weights)
    np.testing.assert_allclose(np.asarray(r.weights)[nonzero], 1 / len(nonzero))  # equal weights


def test_gradient_never_worse_than_average_and_keeps_the_best_seen(results):
    r, avg = results["gradient"], results["average"]
    assert r.merged_loss <= avg.merged_loss
    assert r.merged_loss < avg.merged_loss - 0.1  # it learns to down-weight the poor candidate
    assert r.weights[3] < 0.25
    losses = [t["loss"] for t in r.trace]
    assert len(losses) == 51
    assert losses[0] == pytest.approx(avg.merged_loss, rel=1e-5)  # z = 0 is the average
    assert r.merged_loss == pytest.approx(min(losses), rel=1e-5)
    lrs = [t["lr"] for t in r.trace]
    assert lrs[0] == pytest.approx(0.05) and lrs[-1] == pytest.approx(0.0005)


def test_inverse_loss_weights_are_inverse_squared_losses(results):
    r = results["inverse-loss"]
    inv = np.asarray(r.candidate_losses) ** -2.0
    np.testing.assert_allclose(r.weights, inv / inv.sum(), rtol=1e-12)


def test_softmax_gradient_is_the_exact_derivative(tmp_path):
    """Analytic dL/dz against central finite differences of the float64 merge (float64 model)."""
    folders, held_out = cached_family(3)
    doubled = []
    for i, f in enumerate(folders):
        m = TinyFlowPolicy.from_pretrained(f).double()
        m.save_pretrained(tmp_path / f"d{i}")
        doubled.append(tmp_path / f"d{i}")
    batches = [{k: v.double() if isinstance(v, torch.Tensor) else v for k, v in b.items()}
               for b in as_batches(held_out, 64)]
    with one_thread():
        sc = search.MergeScorer(Candidates(doubled), TinyFlowPolicy.from_pretrained(doubled[0]).double(),
                                ValidationObjective(batches, seed=1))
        fn = search.SoftmaxMixObjective(sc)
        assert "embed.weight" not in fn.names  # frozen, identical in every candidate: not stacked
        assert "net.0.weight" in fn.names
        z = torch.tensor([0.3, -0.2, 0.1])
        loss, grad = fn(z)
        eps = 1e-4
        fd = []
        for i in range(3):
            dz = torch.zeros(3, dtype=torch.float64)
            dz[i] = eps
            plus = sc(torch.softmax(z.double() + dz, 0).numpy())
            minus = sc(torch.softmax(z.double() - dz, 0).numpy())
            fd.append((plus - minus) / (2 * eps))
    assert loss == pytest.approx(sc(torch.softmax(z.double(), 0).numpy()), rel=1e-6)
    assert abs(float(grad.sum())) < 1e-6  # softmax: the gradient is orthogonal to (1, ..., 1)
    np.testing.assert_allclose(grad.double().numpy(), fd, rtol=1e-4, atol=1e-7)
    assert np.abs(fd).max() > 1e-3  # not a trivially zero gradient


def test_scorer_refuses_tensors_the_model_does_not_have(tmp_path):
    folders, held_out = cached_family(3)

    class Smaller(TinyFlowPolicy):
        def state_dict(self, *a, **k):
            sd = super().state_dict(*a, **k)
            sd.pop("net.4.bias")
            return sd

    with pytest.raises(MergeInputError, match="tensor 'net.4.bias' of the checkpoint is not in the model"):
        search.MergeScorer(Candidates(folders), Smaller(), ValidationObjective(as_batches(held_out, 64)))
