"""How a console script enters a node: SIGINT and SIGTERM are held while the node module
(and with it rclpy and the message packages) is imported, then the node's `main` runs.

Why: a SIGINT that lands while Python imports one of ROS's C extensions raises
KeyboardInterrupt inside the extension's initialisation, which pybind11 turns into
`ImportError: initialization failed` and an exit code of 1: a node told to stop during its
start-up would look like one that crashed.  Held (blocked) signals stay pending: they are
delivered the moment the imports are done, stop the node with exit code 0 before it
starts, or, if none came, `main` installs its own handlers (cbc_sim.node_runtime.run_nodes).
SIGUSR1 writes every thread's Python stack to stderr from here on, imports included (`cbc
launch` sends it to a node that does not stop, before killing it: a node stuck in an import
shows where, instead of dying on SIGUSR1's default action).  The price of the hold: an import
that hangs does not stop on Ctrl-C; SIGUSR1 shows where it hangs, SIGKILL stops it.

ROS-free and small on purpose: importing this module is the only work done before the hold.
"""

from __future__ import annotations

import faulthandler
import importlib
import signal
from contextlib import contextmanager
from typing import Callable, Iterator

HELD_SIGNALS = frozenset({signal.SIGINT, signal.SIGTERM})


@contextmanager
def signals_held(signals: frozenset = HELD_SIGNALS) -> Iterator[None]:
    """Block `signals` for the block's duration; one that came meanwhile is delivered at the
    end (for SIGINT with Python's default handler: a KeyboardInterrupt raised on leaving)."""
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, signals)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def default_sigint() -> None:
    """SIGINT back to its default action: a child's `preexec_fn` (before exec).  A run started
    as a background job of a non-interactive shell (`nohup make test &`, some CI runners) has
    SIGINT ignored, and its children would inherit that: a node then drops a SIGINT that comes
    before run_nodes installs its handler, as no terminal or launcher would make it."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def node_main(module_name: str) -> Callable[[], int]:
    """The console-script function for the node module `module_name` (which has `main()`)."""

    def main() -> int:
        faulthandler.register(signal.SIGUSR1, all_threads=True)
        try:
            with signals_held():
                module = importlib.import_module(module_name)
        except KeyboardInterrupt:
            return 0  # asked to stop before it started: nothing to shut down
        return module.main()

    main.__name__ = main.__qualname__ = f"main_of_{module_name.rpartition('.')[2]}"
    main.__doc__ = f"Import {module_name} with SIGINT and SIGTERM held, then run its main()."
    return main
