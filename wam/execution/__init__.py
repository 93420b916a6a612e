"""Execution policies: which action of which chunk runs on each control step, and when to query.

The runner's control loop (``eval.episode.run_episode``) talks to a policy only through an
:class:`ExecutionPolicy`, so latency-aware schemes (naive async, real-time chunking, decoupled offset /
count, chunk-wise smoothing) plug in without touching the loop. Per control step ``t`` the loop does::

    if execution.wants_query(t):                 # is a new chunk due (given the observation at t)?
        obs = execution.annotate(obs)            # e.g. put the committed prefix / delay in obs.extras
        execution.add_chunk(policy.infer(obs), t)   # the (H, 7) chunk queried at step t
    action = execution.action(t)                 # the (7,) action to execute at step t

``add_chunk`` receives the query step, so a scheme that simulates inference latency can make the
chunk usable only from ``t + delay`` and keep executing the previous chunk meanwhile.
Execution policies know nothing about the model that produced the chunk.
"""

from wam.execution.base import ExecutionPolicy, Sync, make_execution

__all__ = ["ExecutionPolicy", "Sync", "make_execution"]
