"""The stairs crawl: one leg at a time over planned footholds, checked on the episode itself.

:mod:`.expert` holds :class:`~locodata.experts.crawl.expert.StairsExpert`; :mod:`.plan` the
foothold planner, :mod:`.search` and :mod:`.predict` the in-episode search and the rollouts,
:mod:`.tick` the compiled ordinary step, the rest its geometry and kernels.
"""

from __future__ import annotations

from locodata.experts.crawl.expert import StairsExpert
from locodata.experts.crawl.params import CrawlParams

__all__ = ["CrawlParams", "StairsExpert"]
