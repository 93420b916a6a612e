"""Layer 0, the floor of the tree: the interfaces and the one home of each shared fact.

Everything above imports from here; nothing here imports a first-party package above it
(``tests/test_layers.py``). What lives here:

* :mod:`.policy_interface` — ``Observation``, ``Policy``, ``FlowPolicy`` / ``FlowSampler``, ``ZeroPolicy``;
* :mod:`.execution` — the execution policies (which action of which chunk runs at each control step);
* :mod:`.policy_types` — the policy-type registry (one registration per ``model_type``);
* :mod:`.checkpoint_folder` — the checkpoint folder's layout and its model files;
* :mod:`.pretrained` — the one ``save_pretrained`` / ``from_pretrained`` of every model;
* :mod:`.schema` — typed dict <-> dataclass conversion (recipes and model configs);
* :mod:`.flow_matching` — the τ convention and the one Euler integrator;
* :mod:`.fileio` (atomic writes), :mod:`.resolve` (import strings), :mod:`.mp4` (the MP4 encoder),
  :mod:`.rotation` (axis-angle / quaternion / matrix conversions).
"""
