"""Stream a mission to rerun while it runs (`imrisk mission run --rerun ...`).

Subscribes to the mission's detections, predictions, outcomes and trajectories and logs
each through `RerunLogger` on one thread (rerun's stream is not shared across threads
here). Target: ``save:FILE`` (an .rrd), ``spawn`` (a viewer; needs a display) or
``connect:ADDR``. `open_recording` sends the imrisk blueprint first (the same layout as
``imrisk replay --rrd``), and the entities, frames and timelines are those of
`imrisk.consumers.analysis.rerun_log`; the goal appears with the first outcome (which
carries its pose), back-dated to that interaction's start.
"""

from __future__ import annotations

import queue
import threading

from imrisk.schemas import mission_events

from imrisk.consumers.analysis.rerun_log import RerunLogger, open_recording

__all__ = ["LiveRerun", "attach_live"]


class LiveRerun:
    def __init__(self, bus, mission_id: str, target: str):
        self.rec = open_recording(target, recording_id=mission_id)
        self.logger = RerunLogger(self.rec)
        self.logger.log_scene()
        self._q: queue.Queue = queue.Queue()
        self._stop = threading.Event()
        self.logged = 0
        for kind in ("detection", "prediction", "outcome", "trajectory"):
            bus.subscribe(mission_events(mission_id, kind), lambda ev, key: self._q.put(ev))
        self._thread = threading.Thread(target=self._run, name="rerun-live", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        log = {"detection": self.logger.log_detection, "prediction": self.logger.log_prediction,
               "outcome": self.logger.log_outcome, "trajectory": self.logger.log_trajectory}
        while not (self._stop.is_set() and self._q.empty()):
            try:
                ev = self._q.get(timeout=0.1)
            except queue.Empty:
                continue
            log[ev.KIND](ev)
            self.logged += 1

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=30)
        self.logger.flush()
        try:
            self.rec.flush()
        except Exception:
            pass


def attach_live(bus, mission_id: str, target: str) -> LiveRerun:
    return LiveRerun(bus, mission_id, target)
