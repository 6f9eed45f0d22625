"""Health: every component publishes its counters on ``imrisk/@health/<component>``.

A JSON object ``{"component", "pid", "t_ns", "uptime_s", "heap_blocks", "counters": {...}}``
every ``interval_s`` (default 1 s); ``heap_blocks`` is the Python heap's live small
blocks (`sys.getallocatedblocks`): flat in a process that keeps nothing per event, even
where its resident memory moves with the allocators; `imrisk status` subscribes to ``imrisk/@health/*``. A
component that stops publishing simply goes quiet (`imrisk status` shows the last snapshot it got);
the supervisor of `imrisk up` watches its child processes directly.
"""

from __future__ import annotations

import json
import os
import sys
import threading
import time
from typing import Callable

from imrisk.schemas.keys import check_id, health_key

__all__ = ["HealthPublisher"]


class HealthPublisher:
    def __init__(self, bus, component: str, counters: Callable[[], dict], interval_s: float = 1.0):
        self.bus, self.component = bus, check_id("component", component)
        self.counters, self.interval_s = counters, interval_s
        self._stop = threading.Event()
        self._t0 = time.monotonic()
        self._thread: threading.Thread | None = None

    def snapshot(self) -> dict:
        """Counters plus the session's links: ``routers`` and ``peers`` it is connected to,
        and ``errors`` (e.g. ``no_link: …`` naming the session's user and zid: connected to
        no router and no peer — a refused login or a cut link: zenoh itself reports neither
        to the application)."""
        out = {"component": self.component, "pid": os.getpid(), "t_ns": time.time_ns(),
               "uptime_s": round(time.monotonic() - self._t0, 3), "heap_blocks": sys.getallocatedblocks(),
               "counters": self.counters(), "errors": []}
        try:
            info = self.bus.session.info
            out["routers"] = len(list(info.routers_zid()))
            out["peers"] = len(list(info.peers_zid()))
            if out["routers"] == 0 and out["peers"] == 0:
                who = getattr(self.bus, "identity", None)
                out["errors"].append(f"no_link: no router and no peer (user {who or '-'}, "
                                     f"session {self.bus.session.zid()})")
        except Exception:  # a closing session
            pass
        return out

    def start(self) -> "HealthPublisher":
        self._thread = threading.Thread(target=self._run, name=f"health-{self.component}", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        key = health_key(self.component)
        while not self._stop.wait(self.interval_s):
            try:
                self.bus.session.put(key, json.dumps(self.snapshot()).encode())
            except Exception:
                return

    def close(self) -> None:
        self._stop.set()
        if self._thread:
            self._thread.join(timeout=5)
