"""Converters between locodata and other tools' formats (installed as ``locodata.converters``).

- :mod:`locodata.converters.lerobot`: LeRobot dataset v3.0, both ways (``to_lerobot``,
  ``from_lerobot``).
- :mod:`locodata.converters.hf`: Hugging Face ``datasets`` (``to_hf_dataset``, ``hf_features``).
- :mod:`locodata.converters.mcap`: MCAP / ROS 2 bags, both ways (``to_mcap``, ``from_mcap``).

Each module imports its optional dependencies lazily and raises
:class:`locodata.errors.MissingExtraError` naming the extra to install. The command line front end
is ``locodata convert`` (:mod:`locodata.cli.convert`).
"""
