"""Running a trained policy: :class:`~locodata.bc.deploy.policy.Policy`, the ONNX and compiled
(numba) runners, export, and attention maps.

The public names are exported by :mod:`locodata.bc` (``from locodata.bc import Policy``).
"""
