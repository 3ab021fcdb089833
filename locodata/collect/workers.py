"""Worker processes shared by collection and evaluation: set-up in the worker, and a pool of
them as a context manager that stops every worker on exit (normal, error or Ctrl-C).

Example:
    >>> with worker_pool(list(range(3)), workers=1, run=lambda x: x * x) as results:
    ...     sorted(results)
    [0, 1, 4]
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any


def _watch_parent(parent: int) -> None:
    while True:
        time.sleep(1.0)
        if os.getppid() != parent:
            os._exit(1)


def prepare_worker(parent: int, close_fds: tuple[int, ...] = ()) -> None:
    """Call first in a pool initializer: the worker ignores Ctrl-C (the parent handles it) and
    exits when ``parent`` dies.

    Args:
        parent: the parent's pid.
        close_fds: descriptors a forked worker inherited and must not keep open (a flock-ed
            run lock would otherwise outlive a killed parent until the worker exits).
    """
    for fd in close_fds:
        with contextlib.suppress(OSError):
            os.close(fd)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # A forked worker inherits the parent's SIGTERM handler (raise KeyboardInterrupt), which
    # runs only in the main thread: delivered to the watcher thread while the main thread waits
    # on the task queue, it would never run and Pool.terminate() would wait forever.
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True).start()


@contextlib.contextmanager
def worker_pool(items: Sequence[Any], *, workers: int, run: Callable[[Any], Any],
                local: Callable[[], Callable[[Any], Any]] | None = None,
                initializer: Callable[..., None] | None = None, initargs: tuple = (),
                start_method: str = "spawn", ordered: bool = True) -> Iterator[Iterator[Any]]:
    """Results of ``run(item)`` for every item, in this process or in ``workers`` processes.

    Args:
        items: the tasks.
        workers: processes; with ``<= 1`` (or a single item) everything runs here.
        run: the pool task (a picklable module-level function for ``spawn``).
        local: makes the in-process runner (default: ``run`` itself).
        initializer, initargs: the pool initializer (it should call :func:`prepare_worker`).
        start_method: ``fork`` or ``spawn``.
        ordered: results in item order (``imap``) or as they finish (``imap_unordered``).
    """
    if workers <= 1 or len(items) <= 1:
        runner = local() if local is not None else run
        yield (runner(item) for item in items)
        return

    pool = mp.get_context(start_method).Pool(min(workers, len(items)), initializer=initializer,
                                             initargs=initargs)
    try:
        yield (pool.imap if ordered else pool.imap_unordered)(run, items, chunksize=1)
        pool.close()
    finally:
        pool.terminate()
        pool.join()
