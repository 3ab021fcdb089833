"""The ``locodata`` command line: thin wrappers over the library.

Each command module registers on :data:`locodata.cli.app.app`; heavy dependencies are imported
inside the commands, and a missing extra is reported in one line.
"""

from __future__ import annotations

import sys

from locodata.cli.app import app
from locodata.cli import core  # noqa: F401  (registers robots, info, validate)

COMMAND_MODULES = ["collect", "compose", "convert", "train", "evaluate", "publish", "demo"]


def _register_optional() -> None:
    import importlib
    import importlib.util

    for name in COMMAND_MODULES:
        if importlib.util.find_spec(f"locodata.cli.{name}") is not None:
            importlib.import_module(f"locodata.cli.{name}")


_register_optional()


def main(argv: list[str] | None = None) -> int:
    """Entry point: runs the app; LocoDataError becomes one line on stderr and exit 1."""
    from locodata.errors import LocoDataError

    try:
        app(args=argv, standalone_mode=False)
    except LocoDataError as exc:
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except SystemExit as exc:
        return int(exc.code or 0)
    except Exception as exc:  # click usage errors and aborts
        import click

        if isinstance(exc, click.exceptions.ClickException):
            exc.show()
            return exc.exit_code
        if isinstance(exc, click.exceptions.Exit):
            return exc.exit_code
        if isinstance(exc, click.exceptions.Abort):
            return 1
        raise
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
