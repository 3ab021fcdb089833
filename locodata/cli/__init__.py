"""The ``locodata`` command line: thin wrappers over the library.

Each command module registers on :data:`locodata.cli.app.app`; heavy dependencies are imported
inside the commands, and a missing extra is reported in one line.
"""

from __future__ import annotations

import sys

from locodata.cli import core  # noqa: F401  (registers robots, info, validate)
from locodata.cli.app import app

COMMAND_MODULES = ["collect", "compose", "convert", "train", "evaluate", "publish", "demo",
                   "dagger"]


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
        result = app(args=argv, standalone_mode=False)
        if isinstance(result, int) and not isinstance(result, bool):
            return result  # typer.Exit(code) comes back as the return value here
    except LocoDataError as exc:
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except OSError as exc:  # the filesystem refused something (full, read-only, gone)
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"error: {where}{exc.strerror or ' '.join(str(exc).split())}", file=sys.stderr)
        return 1
    except SystemExit as exc:
        return int(exc.code or 0)
    except Exception as exc:  # click usage errors and aborts
        usage, exits, aborts = _click_exception_types()
        if isinstance(exc, usage):
            exc.show()
            return exc.exit_code
        if isinstance(exc, exits):
            return exc.exit_code
        if isinstance(exc, aborts):
            return 1
        raise
    return 0


def _click_exception_types() -> tuple[tuple[type, ...], tuple[type, ...], tuple[type, ...]]:
    """Usage-error, exit and abort classes of click and of the click copy newer typer vendors."""
    import importlib

    modules = []
    for name in ("click.exceptions", "typer._click.exceptions", "typer.exceptions"):
        try:
            modules.append(importlib.import_module(name))
        except ImportError:
            continue

    def collect(attr: str) -> tuple[type, ...]:
        return tuple(getattr(m, attr) for m in modules if isinstance(getattr(m, attr, None), type))

    return collect("ClickException"), collect("Exit"), collect("Abort")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

__all__ = ["COMMAND_MODULES", "app", "main"]
