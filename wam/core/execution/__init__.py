"""Execution policies: which action of which chunk runs on each control step, and when to query.

The runner's control loop (``eval.episode.run_episode``) talks to a policy only through an
:class:`ExecutionPolicy`, and owns latency in simulated time ([LIBERO-LQ]: a chunk queried at step ``t`` is
usable from ``t + d``); the execution policy decides what runs meanwhile and how chunks are joined. The
protocol, the hold action and the alignment conventions are in :mod:`wam.core.execution.base`; one module
per scheme, and ``registry.EXECUTION_POLICIES`` lists them (``wam-eval run --help`` prints each with its
keys and summary, generated from the classes): ``sync`` / ``sync_discard`` (:mod:`.sync`), ``naive_async``
([LIBERO-LQ]), ``rtc`` (real-time chunking, [RTC]), ``rtc_trained`` (training-time RTC), ``legato``,
``vlash``, ``acr`` (the continuation router over ``rtc`` or ``legato``, [LIBERO-LQ]),
``temporal_ensemble`` ([ACT]), ``chunk_smoothing``
(χ0 [Chi0]), ``decoupled`` (offset / count, [Staleness]) and ``prefix_async`` ([ACTSmooth]).

Execution policies know nothing about the model that produced the chunk; ``rtc`` reaches into it through
the :class:`wam.core.policy_interface.FlowSampler` velocity function, ``prefix_async`` through a prefix
policy's ``infer_continuation``, ``rtc_trained`` through ``infer_prefixed``, ``vlash`` through
``infer_ahead``.
"""

from wam.core.execution.acr import ACR
from wam.core.execution.base import ExecutionConfigError, ExecutionPolicy
from wam.core.execution.chunk_smoothing import ChunkSmoothing
from wam.core.execution.decoupled import Decoupled
from wam.core.execution.legato import Legato
from wam.core.execution.naive_async import NaiveAsync
from wam.core.execution.prefix_async import PrefixAsync
from wam.core.execution.registry import (
    EXECUTION_POLICIES,
    canonical_spec,
    check_execution,
    execution_help,
    latency_study_rows,
    make_execution,
    parse_spec,
)
from wam.core.execution.rtc import RTC, guidance_weight, guided_velocity, prefix_weights
from wam.core.execution.rtc_trained import RTCTrained
from wam.core.execution.sync import Sync, SyncDiscard
from wam.core.execution.temporal_ensemble import TemporalEnsemble
from wam.core.execution.vlash import Vlash

__all__ = [
    "ACR",
    "EXECUTION_POLICIES",
    "RTC",
    "RTCTrained",
    "ChunkSmoothing",
    "Decoupled",
    "ExecutionConfigError",
    "ExecutionPolicy",
    "Legato",
    "NaiveAsync",
    "PrefixAsync",
    "Sync",
    "SyncDiscard",
    "TemporalEnsemble",
    "Vlash",
    "canonical_spec",
    "check_execution",
    "execution_help",
    "guidance_weight",
    "guided_velocity",
    "latency_study_rows",
    "make_execution",
    "parse_spec",
    "prefix_weights",
]
