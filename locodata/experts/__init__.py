"""Experts that drive :class:`~locodata.sim.LocoEnv`: the registry and the built-ins.

``trot`` (:mod:`.trot`: flat ground, slopes and its stairs mode), ``stairs`` (:mod:`.crawl`:
the quasi-static crawl with its episode search), and policy files (``onnx:PATH``,
``torchscript:PATH``: :mod:`.policy_file`). ``auto`` picks one per robot and terrain.

Example:
    >>> from locodata import robots
    >>> from locodata.experts import make_expert
    >>> make_expert("auto", robots.get("go1"), "flat").name
    'trot'
"""

from __future__ import annotations

from locodata.experts.base import Expert, ExpertError
from locodata.experts.registry import (
    AUTO_EXPERTS,
    available_experts,
    make_expert,
    register_expert,
    resolve_expert_name,
)

__all__ = [
    # what an expert is
    "Expert", "ExpertError",
    # the registry
    "AUTO_EXPERTS", "available_experts", "make_expert", "register_expert", "resolve_expert_name",
]
