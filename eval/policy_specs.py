"""Resolve a ``--policy`` spec to a policy object.

A spec is one of

* ``oracle``: the scripted privileged-state policy (:class:`eval.oracle.OraclePolicy`);
* ``zero``: holds still, gripper open (:class:`wam.policy.ZeroPolicy`);
* a checkpoint folder (holds ``model_config.json``): :func:`wam.checkpoint.load_checkpoint_policy`;
* ``module:factory``: ``factory()`` (``module:factory:ARG`` passes the string ``ARG``) returns any
  object with ``reset(task)`` and ``infer(obs) -> (H, 7)``;
* ``ws://HOST:PORT`` (or ``wss://``): a policy server speaking openpi's protocol (``wam-serve`` or
  openpi's own), through :class:`eval.serving.client.RemotePolicy`. Checking the spec connects and
  validates the server's metadata (bounded wait), so an unreachable or incompatible server is an
  error before any episode runs.

Specs are plain strings so that each worker process can build its own policy.
"""

from __future__ import annotations

from pathlib import Path

from wam.checkpoint import MODEL_CONFIG, is_model_folder, load_checkpoint_policy, read_model_config
from wam.policy import Policy, ZeroPolicy
from wam.resolve import resolve, split_spec

BUILTINS = ("oracle", "zero")


def _is_remote(spec: str) -> bool:
    return spec.startswith(("ws://", "wss://"))


def policy_metadata(spec: str) -> dict:
    """What a policy declares without being built: a ``ws://`` server's metadata (checked), else ``{}``."""
    if not _is_remote(spec):
        return {}
    from eval.serving.client import fetch_metadata

    return fetch_metadata(spec)


def _is_checkpoint(spec: str) -> bool:
    return is_model_folder(spec)


def check_policy_spec(spec: str) -> str:
    """Validate ``spec`` without building the policy; returns its canonical form.

    Raises ``ValueError`` naming the spec and what is wrong with it.
    """
    if spec in BUILTINS:
        return spec
    if _is_remote(spec):
        from eval.serving.client import RemotePolicyError, ServerMetadataError, fetch_metadata

        try:
            fetch_metadata(spec)
        except (RemotePolicyError, ServerMetadataError) as e:
            raise ValueError(f"policy {spec!r}: {e}") from None
        return spec
    if _is_checkpoint(spec):
        return str(Path(spec).resolve())
    if Path(spec).exists():
        raise ValueError(
            f"policy {spec!r}: folder has no {MODEL_CONFIG}, so it is not a checkpoint folder"
        )
    if ":" not in spec:
        raise ValueError(
            f"policy {spec!r}: not a built-in ({', '.join(BUILTINS)}), a checkpoint folder nor module:factory"
        )
    module_name, attr, _ = split_spec(spec)
    factory = resolve(f"{module_name}:{attr}", "policy")  # ResolveError (a ValueError) names the spec
    if not callable(factory):
        raise ValueError(f"policy {spec!r}: module {module_name!r} has no callable {attr!r}")
    return spec


def trained_tasks(spec: str) -> list[tuple[str, int]] | None:
    """The ``(suite, task_id)`` pairs a policy says it was trained on, or None when it says nothing.

    A checkpoint whose ``model_config.json`` lists ``tasks`` (``[suite, task_id, instruction]`` rows, as the
    privileged-state policy writes) declares them; so does a policy server whose metadata has ``tasks``
    (``wam-serve`` serving such a checkpoint). Other policies declare nothing.
    """
    if _is_remote(spec):
        trained = policy_metadata(spec).get("tasks")
    elif _is_checkpoint(spec):
        trained = read_model_config(spec).get("tasks")
    else:
        return None
    return [(str(s), int(t)) for s, t, *_ in trained] if trained else None


def check_policy_tasks(spec: str, tasks: list[tuple[str, int]]) -> None:
    """Refuse, before any episode runs, ``(suite, task_id)`` pairs a policy says it was not trained on
    (:func:`trained_tasks`); policies that declare nothing are not checked."""
    trained = trained_tasks(spec)
    if trained is None:
        return
    known = set(trained)
    missing = [(s, t) for s, t in tasks if (s, t) not in known]
    if missing:
        suites = sorted({s for s, _ in known})
        bad_suites = sorted({s for s, _ in missing} - set(suites))
        what = f"suite(s) {bad_suites}" if bad_suites else f"tasks {missing[:6]}"
        where = "its server" if _is_remote(spec) else Path(spec) / MODEL_CONFIG
        raise ValueError(
            f"policy {spec}: {what} not trained on; {where} lists {len(known)} tasks of {suites}"
        )


def load_policy(spec: str) -> Policy:
    """Build the policy named by ``spec`` (see the module docstring)."""
    if _is_remote(spec):  # connecting is the check
        from eval.serving.client import RemotePolicy

        return RemotePolicy(spec)
    spec = check_policy_spec(spec)
    if spec == "zero":
        return ZeroPolicy()
    if spec == "oracle":
        from eval.oracle import OraclePolicy

        return OraclePolicy()
    if _is_checkpoint(spec):
        return load_checkpoint_policy(spec)
    module_name, attr, arg = split_spec(spec)
    factory = resolve(f"{module_name}:{attr}", "policy")
    policy = factory() if arg is None else factory(arg)
    for method in ("reset", "infer"):
        if not callable(getattr(policy, method, None)):
            raise ValueError(
                f"policy {spec!r}: the factory returned {type(policy).__name__}, which has no {method}()"
            )
    return policy
