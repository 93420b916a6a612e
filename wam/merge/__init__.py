"""Model arithmetic ([Chi0] Section III-B, Eq. 2): theta_merged = sum_i alpha_i theta_i, alpha on the simplex.

- :mod:`~wam.merge.candidates`: checking candidate checkpoints and the streamed float64 weighted sum.
- :mod:`~wam.merge.objective`: the deterministic validation objective (the model's own loss).
- :mod:`~wam.merge.search`: ``average``, ``inverse-loss``, ``greedy``, ``gradient`` (+ manual weights).
- :mod:`~wam.merge.writer`: streaming safetensors writer, staged atomic output folder.
- :mod:`~wam.merge.pipeline`: :func:`run_merge`, used by the ``wam-merge`` CLI (:mod:`~wam.merge.cli`).
"""

from wam.merge.candidates import Candidates, MergeInputError, check_weights
from wam.merge.objective import ValidationObjective
from wam.merge.pipeline import run_merge
from wam.merge.search import METHODS, MergeScorer, SearchResult

__all__ = [
    "METHODS", "Candidates", "MergeInputError", "MergeScorer", "SearchResult", "ValidationObjective",
    "check_weights", "run_merge",
]
