"""Test helper: a stream simulator played on its own thread (loopback LSL only)."""

from __future__ import annotations

import threading
from typing import Any


def sim_thread(sim: Any, wait: float, stop: threading.Event,
               logs: dict[str, Any] | None = None) -> threading.Thread:
    """A daemon thread (not started) that waits up to ``wait`` s for a consumer, plays
    ``sim`` until its end or ``stop``, keeps the play log in ``logs["sim"]`` and closes
    the simulator whatever happens."""
    def play() -> None:
        try:
            sim.wait_for_consumers(wait)
            out = sim.play(stop=stop)
            if logs is not None:
                logs["sim"] = out
        finally:
            sim.close()

    return threading.Thread(target=play, daemon=True)
