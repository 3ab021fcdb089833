"""The trot: a feedback trot for flat ground and slopes, with a stairs mode (:mod:`.stairs_mode`).

:mod:`.expert` holds :class:`~locodata.experts.trot.expert.TrotExpert`; :mod:`.kernel` and
:mod:`.footing_kernel` its compiled control step and foothold rules.
"""
