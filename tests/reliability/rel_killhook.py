"""Imported first by a child process to SIGKILL itself at the K-th filesystem event.

Events are the calls that change what is on disk: file opens for writing, renames, fsyncs,
unlinks, directory creation and removal, copies. ``LOCODATA_KILL_AT=K`` kills at event K (so
every gap between two filesystem changes can be hit, including "temp file written but not yet
renamed"); ``K=0`` only counts, and ``LOCODATA_KILL_COUNT_FILE`` receives the count at exit.

Usage (what :mod:`rel_kill` runs)::

    python -c "import rel_killhook; rel_killhook.main()" collect --robots go1 ...
"""

from __future__ import annotations

import atexit
import builtins
import io
import os
import shutil
import signal
import sys

KILL_AT = int(os.environ.get("LOCODATA_KILL_AT", "0"))
COUNT_FILE = os.environ.get("LOCODATA_KILL_COUNT_FILE")
_events = 0
_PID = os.getpid()


def _tick() -> None:
    global _events
    if os.getpid() != _PID:  # a forked/spawned helper: not counted
        return
    _events += 1
    if KILL_AT and _events >= KILL_AT:
        os.kill(_PID, signal.SIGKILL)


def _wrap(module, name: str) -> None:
    original = getattr(module, name)

    def hooked(*args, **kwargs):
        _tick()
        result = original(*args, **kwargs)
        _tick()
        return result

    hooked.__wrapped__ = original
    setattr(module, name, hooked)


for _name in ("replace", "rename", "fsync", "unlink", "remove", "rmdir", "mkdir", "makedirs",
              "fchmod", "link", "symlink", "truncate", "ftruncate"):
    if hasattr(os, _name):
        _wrap(os, _name)
for _name in ("copyfile", "copy2", "copytree", "rmtree", "move"):
    _wrap(shutil, _name)

_open = builtins.open


def _hooked_open(file, mode="r", *args, **kwargs):
    writing = any(c in mode for c in "wax+")
    if writing:
        _tick()
    f = _open(file, mode, *args, **kwargs)
    if writing and isinstance(f, io.BufferedWriter | io.BufferedRandom | io.TextIOWrapper):
        return _TickingFile(f)
    return f


class _TickingFile:
    """A writable file whose writes and close count as events (a kill between two writes
    leaves a half-written file, as a real crash would)."""

    def __init__(self, f) -> None:
        self._f = f

    def write(self, data):
        _tick()
        return self._f.write(data)

    def close(self):
        _tick()
        return self._f.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def __getattr__(self, name):
        return getattr(self._f, name)

    def __iter__(self):
        return iter(self._f)


builtins.open = _hooked_open
io.open = _hooked_open


@atexit.register
def _report() -> None:
    if COUNT_FILE and os.getpid() == _PID:
        with _open(COUNT_FILE, "w") as f:
            f.write(str(_events))


def main() -> None:
    """Run the locodata CLI with ``sys.argv[1:]`` (or ``-m module`` + args)."""
    args = sys.argv[1:]
    if args[:1] == ["--python"]:  # run a Python snippet instead of the CLI
        code = args[1]
        sys.argv = ["-c", *args[2:]]
        exec(compile(code, "<kill-target>", "exec"), {"__name__": "__main__"})
        return
    from locodata.cli import main as cli_main

    sys.exit(cli_main(args))
