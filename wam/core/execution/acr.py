"""Adaptive Continuation Routing ([LIBERO-LQ] Section 4.2, ACR): a trained router picks RETAIN or RELEASE.

``acr:router=CKPT[,threshold=0.5]`` wraps the continuation scheme the router was trained for (its config's
``base_execution``: ``rtc:...`` or ``legato:...``, RETAIN's setting) and, at every replanning boundary
(:mod:`wam.core.execution.routing`), asks the router ``p_k = ACR(z_k, R_k)`` with ``z_k`` the policy's pooled
encoding of the query's observation (read from the encoding the query makes anyway) and ``R_k`` the previous
chunk's tail zero-padded to H; ``b_k = RELEASE`` iff ``p_k > threshold`` (0.5 in the paper). Everything else
(timeline, committed prefix, guidance or ramp) is the wrapped scheme's.

The router model is found through the policy-type registry (type ``continuation_router``, so this layer names
no module of :mod:`wam.policies`). Checked before any episode (named
:class:`~wam.core.execution.base.ExecutionConfigError`): a router path that is not a router, a policy that is
not the checkpoint the router was trained on (``model_fingerprint``), a delay other than the router's, and the
wrapped scheme's own rules. Per episode, :attr:`ACR.decisions` lists ``(step, release)`` and
:attr:`ACR.router_seconds` the wall-clock time of each decision (features and router forward), the overhead
the paper calls negligible (``benchmarks/acr_overhead.py`` measures it).
"""

from __future__ import annotations

import time

import numpy as np

from wam.core.execution.base import ExecutionConfigError, ExecutionPolicy
from wam.core.execution.routing import Boundary, RoutedContinuation

ROUTER_TYPE = "continuation_router"


def load_router(path: str):
    """The router model at ``path`` (an :class:`ExecutionConfigError` naming it when it is not one)."""
    from wam.core.policy_types import get_policy_type, policy_type_of

    try:
        entry = policy_type_of(path)
    except (OSError, ValueError) as e:
        raise ExecutionConfigError(f"acr: router={path!r} is not a checkpoint folder ({e})") from None
    if entry.name != ROUTER_TYPE:
        raise ExecutionConfigError(f"acr: router={path!r} is a {entry.name!r} checkpoint, not {ROUTER_TYPE}")
    return get_policy_type(ROUTER_TYPE).model_class().from_pretrained(path)


class ACR(ExecutionPolicy):
    """RTC or Legato-style continuation with a trained RETAIN / RELEASE router (module docstring)."""

    name = "acr"
    params = {"router": "", "threshold": 0.5}
    #: needs a router trained for the policy: kept out of the latency study's generic rows
    latency_study: dict[str, str] = {}

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        path = str(self.options["router"])
        if not path:
            raise ExecutionConfigError("acr: router=CKPT is required (a continuation_router checkpoint)")
        threshold = float(self.options["threshold"])
        if not 0.0 <= threshold <= 1.0:
            raise ExecutionConfigError(f"acr: threshold={threshold} must lie in [0, 1]")
        from wam.core.execution.registry import make_execution

        self.router = load_router(path)
        from wam.core.checkpoint_folder import model_fingerprint

        self.router_fingerprint = model_fingerprint(path)
        base = self.router.config.base_execution
        inner = make_execution(base)
        if not isinstance(inner, RoutedContinuation):
            raise ExecutionConfigError(
                f"acr: the router's base_execution {base!r} has no RETAIN / RELEASE decision (rtc or legato)"
            )
        inner.decider = self._decide
        self.inner = inner
        self.needs_velocity = inner.needs_velocity
        self.requires = (*inner.requires, "flow_sampler", "fingerprint")
        self.requires_what = inner.requires_what or "a flow policy loaded from the router's base checkpoint"
        self.router_seconds: list[float] = []

    # ------------------------------------------------------------------ validation
    def bind(self, policy) -> None:
        """The wrapped scheme's bind (``check_execution`` has checked every attribute in ``requires``, the
        wrapped scheme's included), then the router's base checkpoint against the policy."""
        if self.inner.requires:
            self.inner.bind(policy)
        want, have = self.router.config.base_fingerprint, getattr(policy, "fingerprint", None)
        if have != want:
            raise ExecutionConfigError(
                f"acr: router={self.options['router']!r} was trained for the checkpoint {want}, but the "
                f"policy is {have or 'not loaded from a checkpoint'}: a router routes the policy it was "
                "labelled with"
            )

    def configure(self, delay: int, horizon: int | None = None, measured: bool = False) -> None:
        super().configure(delay, horizon, measured)
        want = self.router.config.base_delay
        if measured or delay != want:
            got = "a measured latency" if measured else f"d={delay}"
            raise ExecutionConfigError(
                f"acr: router={self.options['router']!r} was trained at the fixed delay d={want}, the run "
                f"has {got}"
            )
        if horizon is not None and horizon != self.router.config.horizon:
            raise ExecutionConfigError(
                f"acr: the router reads tails of H={self.router.config.horizon}, the policy's chunks have "
                f"H={horizon}"
            )
        self.inner.configure(delay, horizon, measured)

    def whole_chunks(self) -> bool:
        return self.inner.whole_chunks()

    # ------------------------------------------------------------------ the episode protocol
    @property
    def decisions(self) -> list[tuple[int, bool]]:
        return getattr(self.inner, "decisions", [])

    def reset(self) -> None:
        self._reset_hold()
        self.inner.reset()
        self.router_seconds = []

    def wants_query(self, step: int) -> bool:
        return self.inner.wants_query(step)

    def receive(self, chunk: np.ndarray, query_step: int, step: int, chunk_id: int) -> None:
        self.inner.receive(chunk, query_step, step, chunk_id)

    def _produce(self, policy, obs, step: int, delay: int) -> np.ndarray:
        return self.inner._produce(policy, obs, step, delay)

    def _select(self, step: int):
        return self.inner._select(step)

    def _decide(self, boundary: Boundary) -> bool:
        start = time.perf_counter()
        reference, mask = boundary.reference()
        p = self.router.probability(boundary.features(), reference, mask)
        self.router_seconds.append(time.perf_counter() - start)
        return p > float(self.options["threshold"])

    def identity(self) -> str:
        """Every parameter and the router's content: a router retrained in the same folder is another run."""
        return f"{self.resolved()} [router {self.router_fingerprint}]"

    def describe(self) -> dict:
        return {**super().describe(), "base_execution": self.inner.spec()}
