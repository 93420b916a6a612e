"""``--execution NAME[:key=value,...]``: the registry of execution policies, building one and validating it.

:data:`EXECUTION_POLICIES` is the one list of schemes: adding one is a module with an
:class:`~wam.core.execution.base.ExecutionPolicy` subclass and its class in that tuple. Everything that
lists schemes is generated from it — the ``--execution`` help (:func:`execution_help`), the latency
study's rows (:func:`latency_study_rows`) — and the contract tests run over it. Keys are each class's
``params`` (documented in its module). ``sync:N`` is accepted as ``sync:execute=N``. Unknown names, unknown
keys and bad values are :class:`~wam.core.execution.base.ExecutionConfigError` s naming them.

:func:`check_execution` applies the rules that need the policy, before any episode runs:

* the execution's own parameter rules against the delay and the policy's declared ``horizon`` (when it
  has none, the runner checks again on the first chunk with its real length);
* a scheme that guides sampling (``rtc``) needs a policy with a velocity function
  (:class:`wam.core.policy_interface.FlowPolicy`: a callable ``flow_sampler``);
* a scheme that hands the policy a committed prefix needs a policy trained for it (the scheme's
  ``requires``): ``prefix_async`` an ACTSmooth checkpoint (``infer_continuation``, ``max_delay``,
  ``past_prefix``), ``rtc_trained`` a flow policy trained with prefixes (``infer_prefixed``,
  ``trained_max_delay``; ``legato`` also ``trained_max_ramp``), ``vlash`` one trained with future robot
  states (``infer_ahead``, ``vlash_max_offset``); the scheme then reads and checks what it was trained for;
* a policy with ``requires_whole_chunks = True`` (the self-feedback world-action model, whose fed-back
  video block is aligned only when exactly one whole chunk runs between two queries) accepts only an
  execution that runs every chunk whole, positions ``0 .. H-1`` in order, with the next query right after
  its last action: a fixed delay ``d = 0``, no staleness (``S = 0``), and ``sync`` (whole chunks),
  ``sync_discard`` (at ``d = 0`` the same), ``naive_async`` / ``rtc`` with ``execute = H`` (at ``d = 0``
  the same as ``sync``) or ``decoupled`` with ``offset = 0, count = H``. Temporal ensembling and
  chunk-wise smoothing never qualify (they blend chunks); ``--latency measured`` never does (``d >= 1``).
"""

from __future__ import annotations

from wam.core.execution.acr import ACR
from wam.core.execution.base import ExecutionConfigError, ExecutionPolicy
from wam.core.execution.chunk_smoothing import ChunkSmoothing
from wam.core.execution.decoupled import Decoupled
from wam.core.execution.legato import Legato
from wam.core.execution.naive_async import NaiveAsync
from wam.core.execution.prefix_async import PrefixAsync
from wam.core.execution.rtc import RTC
from wam.core.execution.rtc_trained import RTCTrained
from wam.core.execution.sync import Sync, SyncDiscard
from wam.core.execution.temporal_ensemble import TemporalEnsemble
from wam.core.execution.vlash import Vlash

EXECUTION_POLICIES: dict[str, type[ExecutionPolicy]] = {
    cls.name: cls
    for cls in (
        Sync,
        SyncDiscard,
        NaiveAsync,
        RTC,
        RTCTrained,
        Legato,
        ACR,
        Vlash,
        TemporalEnsemble,
        ChunkSmoothing,
        Decoupled,
        PrefixAsync,
    )
}


def execution_help() -> str:
    """One line per registered scheme: ``name[:key=default,...]  summary`` (the ``--execution`` help)."""
    rows = []
    for name, cls in EXECUTION_POLICIES.items():
        keys = ",".join(f"{k}={'auto' if v is None else v}" for k, v in cls.params.items())
        rows.append((f"{name}:{keys}" if keys else name, cls.summary()))
    width = max(len(a) for a, _ in rows)
    return "\n".join(f"  {a:<{width}}  {b}" for a, b in rows)


def latency_study_rows() -> dict[str, str]:
    """label -> spec template (``{s}`` = actions per query) of every scheme's latency-study rows."""
    out: dict[str, str] = {}
    for cls in EXECUTION_POLICIES.values():
        out.update(cls.latency_rows())
    return out


def parse_spec(spec: str) -> tuple[str, dict[str, str]]:
    """``"name:k1=v1,k2=v2"`` -> ``(name, {k1: v1, k2: v2})`` (values still strings)."""
    name, _, rest = str(spec).strip().partition(":")
    name = name.strip().lower()
    if name not in EXECUTION_POLICIES:
        raise ExecutionConfigError(
            f"unknown execution policy {name!r} in {spec!r}; known: {', '.join(EXECUTION_POLICIES)}"
        )
    params: dict[str, str] = {}
    rest = rest.strip()
    if not rest:
        return name, params
    if name == "sync" and "=" not in rest:  # the older spelling sync:N
        return name, {"execute": rest}
    for item in rest.split(","):
        key, eq, value = item.partition("=")
        key, value = key.strip(), value.strip()
        if not eq or not key or not value:
            raise ExecutionConfigError(f"bad execution spec {spec!r}: {item!r} is not key=value")
        if key in params:
            raise ExecutionConfigError(f"bad execution spec {spec!r}: key {key!r} given twice")
        params[key] = value
    return name, params


def make_execution(spec: str) -> ExecutionPolicy:
    """Build the execution policy named by ``spec`` (module docstring); not yet configured."""
    name, params = parse_spec(spec)
    try:
        return EXECUTION_POLICIES[name](**params)
    except ExecutionConfigError as e:
        raise ExecutionConfigError(f"bad execution spec {spec!r}: {e}") from None


def canonical_spec(spec: str) -> str:
    """Canonical spelling of ``spec``, defaults dropped, keys sorted: ``sync:8`` -> ``sync:execute=8``."""
    return make_execution(spec).spec()


def check_execution(
    execution: ExecutionPolicy,
    policy,
    delay: int,
    horizon: int | None = None,
    staleness: int = 0,
    measured: bool = False,
) -> None:
    """Configure ``execution`` for ``policy`` under delay ``d`` and validate (module docstring).

    ``horizon``: the chunk length when known from a real chunk; default: the policy's declared
    ``horizon`` attribute, else unknown. A declared horizon that differs from a real chunk's length is
    an error too. Raises :class:`ExecutionConfigError`.
    """
    declared = getattr(policy, "horizon", None)
    if declared is not None and horizon is not None and int(declared) != int(horizon):
        raise ExecutionConfigError(
            f"{type(policy).__name__} declares horizon {declared} but returned a chunk of {horizon} actions"
        )
    h = int(horizon) if horizon is not None else (int(declared) if declared is not None else None)
    who = f"{execution.name} on {type(policy).__name__}"
    if execution.requires:
        missing = [a for a in execution.requires if not hasattr(policy, a)]
        if missing:
            raise ExecutionConfigError(
                f"{who}: {execution.name} gives the policy a committed prefix, and this policy reads none "
                f"(it has no {', '.join(missing)}; {execution.requires_what} does)"
            )
        execution.bind(policy)
    execution.configure(delay, h, measured)
    if execution.needs_velocity and not callable(getattr(policy, "flow_sampler", None)):
        raise ExecutionConfigError(
            f"{who}: {execution.name} guides sampling through the policy's velocity function, and this "
            "policy has none (no flow_sampler(obs); see wam.core.policy_interface.FlowPolicy)"
        )
    whole = not measured and not staleness and h is not None and execution.whole_chunks()
    if getattr(policy, "requires_whole_chunks", False) and h is not None and not whole:
        raise ExecutionConfigError(
            f"{who}: the policy requires whole chunks (requires_whole_chunks = True: exactly one "
            f"whole chunk of H={h} between queries), but {execution.spec()} with "
            f"{'measured latency' if measured else f'd={delay}'}, S={staleness} does not run every "
            "chunk whole; use sync (execute=H) at d=0, S=0"
        )
