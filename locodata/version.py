"""The release of locodata (one home: the package, the writer and every tool read it here)."""

__version__ = "0.1.0"
