"""The paper's pipeline: ``locodata demo`` and ``locodata reproduce`` (collect → compose →
train → eval per setting, resumable) and the paper's published tables beside ours.
"""

from __future__ import annotations

from locodata.paper.pipeline import (
    SCALES,
    ExperimentError,
    Scale,
    parse_settings,
    run_pipeline,
    scale_named,
)

__all__ = [
    # one run of the pipeline
    "ExperimentError", "run_pipeline", "parse_settings",
    # its scales
    "SCALES", "Scale", "scale_named",
]
