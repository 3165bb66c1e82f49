"""Child processes that must not outlive the process that started them (an agent's process, a
job process, a pool build's workers). It imports nothing heavy, so every layer may use it."""

from __future__ import annotations

import os
import threading
import time


def watch_parent() -> None:
    """End this process within a second of its parent's death, however the parent died (a
    SIGKILL runs none of its clean-up, and an orphan would go on using a core)."""
    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, daemon=True).start()
