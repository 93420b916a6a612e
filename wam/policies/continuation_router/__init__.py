"""The Adaptive Continuation Router ([LIBERO-LQ] Section 4.2, ACR): RETAIN or RELEASE at each boundary.

A registered type that is not a policy: it decides, for a flow policy running real-time chunking (``rtc``) or
Legato-style continuation (``legato``), whether the next chunk keeps the previous chunk's editable overlap
(:mod:`wam.core.execution.routing`). One router per base checkpoint and scheme.

* :mod:`wam.core.continuation_labels` — the label set (in the layer below both its writer and its reader): per
  boundary ``z_k``, ``R_k`` and the forked-rollout label, written by ``wam-eval router-labels``
  (:mod:`eval.router_labels`, forks from :mod:`eval.forks`);
* :mod:`.model` — the router, ``p_k = sigmoid(MLP([z_k, R_k, mask]))`` with the label set's normalisation;
* :mod:`.task` — its training task (``task: continuation_router``, the common trainer);
* :mod:`.tiny` — a tiny random router (tests).

Deployed by ``--execution acr:router=CKPT`` (:mod:`wam.core.execution.acr`): RELEASE iff ``p_k > 0.5``.
"""

from wam.core.policy_types import PolicyType

POLICY_TYPE = PolicyType(
    name="continuation_router",
    model=f"{__name__}.model:ContinuationRouter",
    task=f"{__name__}.task:RouterTask",
    tiny_checkpoint=f"{__name__}.tiny:write_tiny_checkpoint",
)

__all__ = ["POLICY_TYPE"]
