"""Composing training settings: the paper's uneven flat/stair splits and your own.

Example:
    >>> from locodata.compose import compose
    >>> ds = compose(3, ["pool-flat/", "pool-stairs/"], "setting-3/")   # doctest: +SKIP
"""

from __future__ import annotations

from locodata.compose.composer import compose
from locodata.compose.settings import SettingSpec, resolve_setting

__all__ = ["SettingSpec", "compose", "resolve_setting"]
