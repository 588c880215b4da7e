"""gossamer-updraft: a worked external Gossamer plugin (a thermal updraft u(z) = U0 exp(-z/H)).

The entry point ``thermal_updraft = "gossamer_updraft.updraft"`` in
pyproject.toml makes Gossamer find :mod:`gossamer_updraft.updraft`; a case
switches the term on with ``[plugins] extra = ["thermal_updraft"]``.
"""
