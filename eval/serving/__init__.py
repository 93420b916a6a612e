"""Serving: a policy behind openpi's websocket protocol, and the client the runner evaluates it through.

* :mod:`eval.serving.wire`: msgpack-numpy frames (openpi's format, [openpi]; nothing pickled), the LIBERO
  observation / reply dicts and our protocol extensions (episode reset, control step, privileged
  environment state).
* :mod:`eval.serving.server`: :class:`~eval.serving.server.PolicyServer` serves any ``--policy`` spec
  of :mod:`eval.policy_specs` (``wam-serve``, :mod:`eval.serving.cli`).
* :mod:`eval.serving.client`: :class:`~eval.serving.client.RemotePolicy`, the ``ws://HOST:PORT``
  policy spec of ``wam-eval`` (ours or any openpi server).
* :mod:`eval.serving.timing`: p50 / p95 of the per-call server and round-trip times.

It lives in ``eval`` because the server resolves policies the way the runner does; ``wam`` stays free
of it.
"""
