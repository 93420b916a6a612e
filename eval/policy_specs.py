"""Resolve a ``--policy`` spec to a policy object.

A spec is one of

* ``oracle``: the scripted privileged-state policy (:class:`eval.oracle.OraclePolicy`);
* ``zero``: holds still, gripper open (:class:`wam.core.policy_interface.ZeroPolicy`);
* a checkpoint folder (holds ``model_config.json``): its type's policy loader
  (:func:`wam.core.policy_types.load_checkpoint_policy`);
* ``module:factory``: ``factory()`` returns any object with ``reset(task)`` and ``infer(obs) -> (H, 7)``;
* ``ws://HOST:PORT`` (or ``wss://``): a policy server speaking openpi's protocol (``wam-serve`` or
  openpi's own), through :class:`eval.serving.client.RemotePolicy`. Checking the spec connects and
  validates the server's metadata (bounded wait), so an unreachable or incompatible server is an
  error before any episode runs.

**Identity.** :func:`policy_identity` is what a run keyed on the policy's *content* compares (an evaluation's
resume, ``wam-eval watch``): a checkpoint's :func:`~wam.core.checkpoint_folder.model_fingerprint` (its model
config, statistics and weights, wherever the folder lies) with its options; the oracle's source; a factory's
module source with its options; a server's declared identity (``wam-serve`` sends the identity of what it
serves as ``policy_identity``) or, for a server that declares none (openpi's), its metadata. A ``ws://``
URL's transport options are not part of it.

A checkpoint or a factory takes keyword options after a ``?``, as a URL's query: ``CKPT?feedback=still``,
``mypkg.policies:make?speed=0.5&seed=3`` (parsed against the loader's or factory's annotations; an
option it does not take is an error naming those it takes). A ``ws://`` spec's query holds transport
options of the client (``?connect_timeout=60``). Specs are plain strings so that each worker process can
build its own policy.
"""

from __future__ import annotations

from pathlib import Path
from urllib.parse import parse_qsl

from wam.core.checkpoint_folder import MODEL_CONFIG, is_model_folder, read_model_config
from wam.core.policy_interface import Policy, ZeroPolicy
from wam.core.policy_types import PolicyTypeError, bind_options, bind_policy_options, load_checkpoint_policy
from wam.core.resolve import resolve

BUILTINS = ("oracle", "zero")


def _is_remote(spec: str) -> bool:
    return spec.startswith(("ws://", "wss://"))


def split_options(spec: str) -> tuple[str, dict[str, str]]:
    """``"TARGET?k=v&k2=v2"`` -> ``(TARGET, {k: v, k2: v2})``; a spec without ``?`` has no options.

    A repeated or empty key is a ``ValueError`` naming the spec. ``ws://`` specs keep their query (the
    client's transport options) and are returned whole.
    """
    if _is_remote(spec) or "?" not in spec:
        return spec, {}
    target, _, query = spec.partition("?")
    pairs = parse_qsl(query, keep_blank_values=True, strict_parsing=False)
    options: dict[str, str] = {}
    for key, value in pairs:
        if not key or key in options:
            raise ValueError(f"policy {spec!r}: option {key!r} is empty or given twice")
        options[key] = value
    if query and not pairs:
        raise ValueError(f"policy {spec!r}: {query!r} is not key=value[&key=value...]")
    return target, options


#: Metadata keys of a policy server that describe the connection, not the policy (not part of its identity).
TRANSPORT_METADATA = ("slots", "max_frame_bytes", "wam_protocol")


def _sha256_of_sources(paths: list[Path]) -> str:
    import hashlib

    digest = hashlib.sha256()
    for path in sorted(paths):
        digest.update(path.name.encode() + b"\0" + path.read_bytes() + b"\n")
    return f"sha256:{digest.hexdigest()}"


def policy_identity(spec: str) -> dict:
    """What the policy named by ``spec`` *is* (module docstring), as a JSON-ready dict."""
    if spec == "zero":
        return {"kind": "zero"}
    if spec == "oracle":
        import eval.oracle
        import eval.scene

        sources = [*Path(eval.oracle.__file__).parent.glob("*.py"), Path(eval.scene.__file__)]
        return {"kind": "oracle", "sha256": _sha256_of_sources(sources)}
    if _is_remote(spec):
        meta = policy_metadata(spec)
        served = meta.get("policy_identity")
        if served is None:  # a server that does not say what it serves: its metadata is all there is
            import hashlib
            import json

            body = {k: v for k, v in meta.items() if k not in TRANSPORT_METADATA}
            text = json.dumps(body, sort_keys=True, default=str).encode()
            served = {"metadata_sha256": hashlib.sha256(text).hexdigest()}
        return {"kind": "server", "served": served}
    target, options = split_options(spec)
    if is_model_folder(target):
        from wam.core.checkpoint_folder import model_fingerprint

        return {"kind": "checkpoint", "sha256": model_fingerprint(target), "options": options}
    import importlib

    module = importlib.import_module(target.partition(":")[0])
    source = getattr(module, "__file__", None)
    return {"kind": "factory", "target": target, "options": options,
            "sha256": _sha256_of_sources([Path(source)]) if source else None}


def policy_metadata(spec: str) -> dict:
    """What a policy declares without being built: a ``ws://`` server's metadata (checked), else ``{}``."""
    if not _is_remote(spec):
        return {}
    from eval.serving.client import fetch_metadata

    return fetch_metadata(spec)


def _checkpoint_of(spec: str) -> Path | None:
    """The checkpoint folder a spec names (options stripped), or None."""
    target, _ = split_options(spec)
    return Path(target) if not _is_remote(spec) and is_model_folder(target) else None


def check_policy_spec(spec: str) -> str:
    """Validate ``spec`` without building the policy; returns its canonical form.

    Raises ``ValueError`` naming the spec and what is wrong with it (an unknown option included).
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
    target, options = split_options(spec)
    query = "?" + "&".join(f"{k}={v}" for k, v in sorted(options.items())) if options else ""
    if is_model_folder(target):
        try:
            bind_policy_options(target, options)
        except PolicyTypeError as e:
            raise ValueError(f"policy {spec!r}: {e}") from None
        return str(Path(target).resolve()) + query
    if Path(target).exists():
        raise ValueError(f"policy {spec!r}: folder has no {MODEL_CONFIG}, so it is not a checkpoint folder")
    if ":" not in target:
        raise ValueError(
            f"policy {spec!r}: not a built-in ({', '.join(BUILTINS)}), a checkpoint folder nor module:factory"
        )
    factory = resolve(target, "policy")  # ResolveError (a ValueError) names the spec
    if not callable(factory):
        raise ValueError(f"policy {spec!r}: {target} is not callable")
    try:
        bind_options(factory, options, f"policy factory {target}")
    except PolicyTypeError as e:
        raise ValueError(f"policy {spec!r}: {e}") from None
    return target + query


def trained_tasks(spec: str) -> list[tuple[str, int]] | None:
    """The ``(suite, task_id)`` pairs a policy says it was trained on, or None when it says nothing.

    A checkpoint whose ``model_config.json`` lists ``tasks`` (``[suite, task_id, instruction]`` rows, as the
    privileged-state policy writes) declares them; so does a policy server whose metadata has ``tasks``
    (``wam-serve`` serving such a checkpoint). Other policies declare nothing.
    """
    folder = _checkpoint_of(spec)
    if _is_remote(spec):
        trained = policy_metadata(spec).get("tasks")
    elif folder is not None:
        trained = read_model_config(folder).get("tasks")
    else:
        return None
    return [(str(s), int(t)) for s, t, *_ in trained] if trained else None


def training_scenes(spec: str):
    """``(provenance document, Scenes)`` of the scenes a policy's training data started from, or None when it
    declares none: a checkpoint's ``provenance.json`` (:mod:`wam.core.scene_provenance`), or the provenance a
    ``wam-serve`` server announces for the checkpoint it serves."""
    from wam.core.checkpoint_folder import PROVENANCE
    from wam.core.scene_provenance import Scenes, read_provenance

    if _is_remote(spec):
        doc = policy_metadata(spec).get("provenance")
        return (doc, Scenes.from_json(doc["scenes"], where=f"{spec} provenance")) if doc else None
    folder = _checkpoint_of(spec)
    if folder is None or not (folder / PROVENANCE).is_file():
        return None
    return read_provenance(folder / PROVENANCE)


def default_execution(spec: str) -> str | None:
    """The execution setting a policy was trained to run with: its recipe's ``execution`` (a checkpoint's
    ``config.json``, or what a ``wam-serve`` server announces), None when it names none."""
    if _is_remote(spec):
        return policy_metadata(spec).get("execution")
    folder = _checkpoint_of(spec)
    recipe = folder / "config.json" if folder is not None else None
    if recipe is None or not recipe.is_file():
        return None
    import json

    try:
        value = json.loads(recipe.read_text()).get("execution")
    except (json.JSONDecodeError, AttributeError) as e:
        raise ValueError(f"{recipe}: not a recipe ({e})") from None
    return value if isinstance(value, str) and value else None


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
        where = "its server" if _is_remote(spec) else _checkpoint_of(spec) / MODEL_CONFIG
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
    target, options = split_options(spec)
    if is_model_folder(target):
        return load_checkpoint_policy(target, **options)
    factory = resolve(target, "policy")
    policy = factory(**bind_options(factory, options, f"policy factory {target}"))
    for method in ("reset", "infer"):
        if not callable(getattr(policy, method, None)):
            raise ValueError(
                f"policy {spec!r}: the factory returned {type(policy).__name__}, which has no {method}()"
            )
    return policy
