"""The worker plugin of the engine's LocalCluster (imported only when a cluster starts)."""

from __future__ import annotations

import signal
import threading

from distributed.diagnostics.plugin import WorkerPlugin


class IgnoreSigint(WorkerPlugin):
    """SIGINT ignored in a LocalCluster's worker processes.

    Ctrl-C in a terminal reaches the whole process group; the client stops the
    batch and closes its cluster, so each worker need not print a
    ``KeyboardInterrupt`` traceback of its own.
    """

    name = "qcar-id-ignore-sigint"

    def setup(self, worker) -> None:
        if threading.current_thread() is threading.main_thread():  # signal's rule
            signal.signal(signal.SIGINT, signal.SIG_IGN)
