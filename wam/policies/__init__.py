"""Layer 3's policy types, one folder each, named after its ``model_type``.

A folder holds the type's config (``config.py``), model (``model.py``), inference policy (``policy.py``),
training task (``task.py``) and a tiny random checkpoint for the contract tests (``tiny.py``); its
``__init__.py`` holds the one registration, ``POLICY_TYPE`` (:class:`wam.core.policy_types.PolicyType`),
named once under ``[project.entry-points."wam.policy_types"]`` in ``pyproject.toml``. Folders never import
one another; what several types share sits beside them (:mod:`.advantage_conditioning`).
"""
