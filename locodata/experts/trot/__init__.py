"""The trot: a feedback trot for flat ground and slopes, with a stairs mode (:mod:`.stairs_mode`).

:mod:`.expert` holds :class:`~locodata.experts.trot.expert.TrotExpert`; :mod:`.kernel` and
:mod:`.footing_kernel` its compiled control step and foothold rules.
"""

from __future__ import annotations

from locodata.experts.trot.expert import TrotExpert
from locodata.experts.trot.stairs_mode import STAIRS_COMMAND_RANGE, StairGait, trot_climbs

__all__ = [
    # the expert
    "TrotExpert",
    # its stairs mode
    "STAIRS_COMMAND_RANGE", "StairGait", "trot_climbs",
]
