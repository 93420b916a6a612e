"""Stage Advantage (χ0 [Chi0], Section III-C): stage-conditioned progress estimation and advantage labels.

A registered type that is not a policy: its inference is labelling a dataset (:mod:`.label`).

* :mod:`.stage_targets` — per-frame stage k of S and progress from a dataset's stage annotations;
* :mod:`.data` — training pairs (s_t, s_{t+Δ}), random Δ of either sign;
* :mod:`.model` — the direct estimator A = f(s, s' | g) and the value-difference baseline V(s') - V(s),
  one encoder; :mod:`.task` — both as the trainer's ``stage_advantage_estimator`` task;
* :mod:`.label` — ``wam-advantage label``: per-frame A and I = 1[A > ε] into a dataset;
* :mod:`.evaluate` — predictions, AUROC, correlation, jitter;
* :mod:`.synthetic` — a procedural stage-annotated world for tests and benchmarks;
* :mod:`.tiny` — a tiny random checkpoint (tests).

The indicator as an input of a policy is :mod:`wam.policies.advantage_conditioning`.
"""

from wam.core.policy_types import PolicyType

POLICY_TYPE = PolicyType(
    name="stage_advantage_estimator",
    model=f"{__name__}.model:AdvantageEstimator",
    task=f"{__name__}.task:AdvantageTask",
    tiny_checkpoint=f"{__name__}.tiny:write_tiny_checkpoint",
)

__all__ = ["POLICY_TYPE"]
