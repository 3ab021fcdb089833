"""A persistent worker process that runs risky reader calls, so a hang or a segfault in a
parser is caught and reported as a failure of that case instead of killing the test run.

The worker is started with ``spawn`` (no fork of a process with arrow threads), imports
locodata once, then runs ``module:function`` calls sent over a pipe. Each call returns an
:class:`Outcome`: ``ok`` (with the function's result), ``error`` (a LocoDataError: type and
message), ``crash`` (any other exception, with its traceback), ``hang`` (no answer within the
timeout; the worker is killed and restarted) or ``died`` (the worker process vanished, e.g. a
segfault; its exit code is recorded).
"""

from __future__ import annotations

import importlib
import multiprocessing as mp
import os
import sys
import traceback
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

HERE = str(Path(__file__).resolve().parent)


@dataclass
class Outcome:
    """What one sandboxed call did."""

    status: str  # ok | error | crash | hang | died
    value: Any = None
    error_type: str = ""
    message: str = ""
    detail: str = ""
    warnings: list[str] = field(default_factory=list)

    def describe(self) -> str:
        if self.status == "ok":
            return f"ok: {self.value!r}"[:500]
        return f"{self.status}: {self.error_type}: {self.message}\n{self.detail}"[:4000]


def _worker(conn, paths: list[str]) -> None:
    sys.path[:0] = [p for p in paths if p not in sys.path]
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    import locodata  # noqa: F401  (warm imports once)
    from locodata.errors import LocoDataError

    while True:
        try:
            msg = conn.recv()
        except EOFError:
            return
        if msg is None:
            return
        target, args, kwargs = msg
        mod, _, name = target.partition(":")
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                fn = getattr(importlib.import_module(mod), name)
                value = fn(*args, **kwargs)
                out = Outcome("ok", value=value)
            except LocoDataError as exc:
                out = Outcome("error", error_type=type(exc).__name__, message=str(exc))
            except BaseException as exc:  # noqa: BLE001 - this is what the fuzzers look for
                out = Outcome("crash", error_type=type(exc).__name__,
                              message=str(exc)[:2000], detail=traceback.format_exc()[-6000:])
        out.warnings = [str(w.message)[:500] for w in caught]
        try:
            conn.send(out)
        except Exception as exc:  # noqa: BLE001 - an unpicklable result is a harness bug
            conn.send(Outcome("crash", error_type="PicklingError", message=str(exc)))


class Sandbox:
    """Runs calls in a long-lived spawned worker; restarts it after a hang or a death."""

    def __init__(self, timeout: float = 60.0, extra_paths: list[str] | None = None) -> None:
        self.timeout = timeout
        self.paths = [HERE, *(extra_paths or [])]
        self.calls = 0
        self._ctx = mp.get_context("spawn")
        self._proc = None
        self._conn = None

    def _start(self) -> None:
        parent, child = self._ctx.Pipe()
        self._proc = self._ctx.Process(target=_worker, args=(child, self.paths), daemon=True)
        self._proc.start()
        child.close()
        self._conn = parent

    def _stop(self, kill: bool) -> None:
        if self._proc is None or self._conn is None:
            self._proc = self._conn = None
            return
        if kill:
            self._proc.kill()
        else:
            try:
                self._conn.send(None)
            except OSError:
                pass
        self._proc.join(10)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(10)
        self._conn.close()
        self._proc = self._conn = None

    def run(self, target: str, *args: Any, timeout: float | None = None, **kwargs: Any) -> Outcome:
        """Call ``module:function(*args, **kwargs)`` in the worker."""
        if self._proc is None or not self._proc.is_alive():
            self._stop(kill=True)
            self._start()
        self.calls += 1
        self._conn.send((target, args, kwargs))
        limit = self.timeout if timeout is None else timeout
        try:
            ready = self._conn.poll(limit)
        except (EOFError, OSError):
            ready = True
        if not ready:
            self._stop(kill=True)
            return Outcome("hang", message=f"no answer within {limit:.0f} s")
        try:
            return self._conn.recv()
        except (EOFError, OSError):
            self._proc.join(10)
            code = self._proc.exitcode
            self._stop(kill=True)
            return Outcome("died", message=f"worker exited with code {code}"
                           + (" (a signal: segfault/abort?)" if code is not None and code < 0
                              else ""))

    def close(self) -> None:
        self._stop(kill=False)

    def __enter__(self) -> Sandbox:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
