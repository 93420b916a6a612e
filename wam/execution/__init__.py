"""Execution policies: which action of which chunk runs on each control step, and when to query.

The runner's control loop (``eval.episode.run_episode``) talks to a policy only through an
:class:`ExecutionPolicy`, and owns latency in simulated time (a chunk queried at step ``t`` is usable
from ``t + d``); the execution policy decides what runs meanwhile and how chunks are joined. The
protocol, the hold action and the alignment conventions are in :mod:`wam.execution.base`; one module
per scheme:

======================  ==========================================================================
``sync``                hold while inference runs, then positions ``0 .. s-1`` (:mod:`.sync`)
``sync_discard``        hold, skip the ``d`` elapsed positions, run ``s`` (latency matching)
``naive_async``         keep running the old chunk, switch at the new one's arrival position
``rtc``                 naive-async timeline, the new chunk sampled with guidance (:mod:`.rtc`)
``temporal_ensemble``   ACT: average every chunk's prediction for the step, weights ``exp(-m i)``
``chunk_smoothing``     χ0: drop the stale head, blend old -> new over an overlap, then the new chunk
``decoupled``           offset ``k`` / count ``e``: run ``a(k) .. a(k+e-1)``, re-query every ``e``
======================  ==========================================================================

Execution policies know nothing about the model that produced the chunk; ``rtc`` alone reaches into
it, through the :class:`wam.policy.FlowSampler` velocity function.
"""

from wam.execution.base import ExecutionConfigError, ExecutionPolicy
from wam.execution.chunk_smoothing import ChunkSmoothing
from wam.execution.decoupled import Decoupled
from wam.execution.naive_async import NaiveAsync
from wam.execution.registry import (
    EXECUTION_POLICIES,
    canonical_spec,
    check_execution,
    make_execution,
    parse_spec,
)
from wam.execution.rtc import RTC, guidance_weight, guided_velocity, prefix_weights
from wam.execution.sync import Sync, SyncDiscard
from wam.execution.temporal_ensemble import TemporalEnsemble

__all__ = [
    "EXECUTION_POLICIES",
    "RTC",
    "ChunkSmoothing",
    "Decoupled",
    "ExecutionConfigError",
    "ExecutionPolicy",
    "NaiveAsync",
    "Sync",
    "SyncDiscard",
    "TemporalEnsemble",
    "canonical_spec",
    "check_execution",
    "guidance_weight",
    "guided_velocity",
    "make_execution",
    "parse_spec",
    "prefix_weights",
]
