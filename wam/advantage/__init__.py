"""Stage Advantage (χ0, Section III-C): stage-conditioned progress estimation and advantage labels.

* :mod:`wam.advantage.stage_targets` — per-frame stage k of S and progress from a dataset's stage annotations;
* :mod:`wam.advantage.data` — training pairs (s_t, s_{t+Δ}), random Δ of either sign;
* :mod:`wam.advantage.model` — the direct estimator A = f(s, s' | g) and the value-difference baseline
  V(s') - V(s), one encoder; :mod:`wam.advantage.task` — both as the trainer's ``advantage`` task;
* :mod:`wam.advantage.label` — ``wam-advantage label``: per-frame A and I = 1[A > ε] into a dataset;
* :mod:`wam.advantage.conditioning` — the indicator as an input of the world-action model;
* :mod:`wam.advantage.evaluate` — predictions, AUROC, correlation, jitter;
* :mod:`wam.advantage.synthetic` — a procedural stage-annotated world for tests and benchmarks.
"""
