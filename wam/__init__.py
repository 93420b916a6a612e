"""wam: world-action models and VLA policies — the foundation (:mod:`wam.core`), the trainer
(:mod:`wam.training`), the policy types (:mod:`wam.policies`) and merging (:mod:`wam.merge`)."""

__version__ = "0.1.0"
