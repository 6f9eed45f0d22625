"""rerun's own viewer, headless, on a recording: what each view reports, and screenshots.

`HeadlessViewer(rrd)` starts ``rerun --headless --port P FILE`` (the real 0.41 viewer,
no window: it renders on whatever Vulkan device exists — on a machine with no GPU,
Debian's ``mesa-vulkan-drivers`` gives llvmpipe) and drives it with
``rerun.experimental.ViewerClient``: `view_errors()` lists every error a view reports
(e.g. "No transform path from … to the view's target frame"), `screenshot()` sets the
time cursor and saves a PNG of the whole viewer (1920×1080).

`vulkan_available()` says whether a Vulkan ICD is installed at all; without one the viewer
cannot start (`ViewerUnavailable`). Waiting is bounded: every wait polls at most
`timeout_s` seconds and then raises; nothing sleeps for a fixed time hoping it was enough.
"""

from __future__ import annotations

import glob
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from imrisk.schemas.errors import ImriskError

__all__ = ["HeadlessViewer", "ViewerUnavailable", "Moment", "mission_moments", "save_screenshots",
           "vulkan_available", "rerun_executable", "group_alive"]

_ICD_DIRS = ("/usr/share/vulkan/icd.d", "/etc/vulkan/icd.d", "/usr/local/share/vulkan/icd.d")


class ViewerUnavailable(ImriskError):
    """The headless viewer could not start or answer (no Vulkan device, no rerun binary …)."""


def vulkan_available() -> bool:
    """True if a Vulkan ICD manifest is installed (a GPU driver or Mesa's llvmpipe)."""
    return any(glob.glob(f"{d}/*.json") for d in _ICD_DIRS)


def rerun_executable() -> str | None:
    """The ``rerun`` CLI of this Python environment, else the one on PATH."""
    here = Path(sys.executable).parent / "rerun"
    return str(here) if here.exists() else shutil.which("rerun")


def group_alive(pgid: int) -> bool:
    """True while any process of group `pgid` exists (zombies included)."""
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class HeadlessViewer:
    """A headless rerun viewer showing one .rrd file; use as a context manager.

    On exit the viewer's process group (the ``rerun`` wrapper and the viewer binary it
    starts, nothing else) is terminated. `log` holds the viewer's stdout/stderr for diagnosis."""

    def __init__(self, rrd: str | Path, *, port: int | None = None, timeout_s: float = 60.0,
                 log: str | Path | None = None):
        self.rrd = Path(rrd)
        self.port = port or _free_port()
        self.timeout_s = float(timeout_s)
        self.log = Path(log) if log else self.rrd.with_suffix(".viewer.log")
        self.proc: subprocess.Popen | None = None
        self.client = None

    def __enter__(self) -> "HeadlessViewer":
        exe = rerun_executable()
        if exe is None:
            raise ViewerUnavailable("no rerun executable", reason="no_rerun", field="rerun", value=None)
        if not vulkan_available():
            raise ViewerUnavailable("no Vulkan device (install mesa-vulkan-drivers for a software one)",
                                    reason="no_vulkan", field="vulkan", value=list(_ICD_DIRS))
        from rerun.experimental import ViewerClient

        with open(self.log, "wb") as out:
            # its own process group: the ``rerun`` entry point is a Python wrapper that starts the
            # viewer binary as a child, and terminating the wrapper alone leaves the viewer running
            self.proc = subprocess.Popen([exe, "--headless", "--port", str(self.port), str(self.rrd)],
                                         stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
        deadline = time.monotonic() + self.timeout_s
        last: Exception | None = None
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise ViewerUnavailable(f"the viewer exited with {self.proc.returncode}: "
                                        f"{self.log.read_text(errors='replace')[-400:]}", reason="viewer_exited",
                                        field="rerun", value=self.proc.returncode)
            try:
                self.client = ViewerClient.connect(f"rerun+http://127.0.0.1:{self.port}/proxy")
                st = self.client.get_state()
                if st.recordings and not st.loading and st.views:
                    return self
            except Exception as e:  # not listening yet
                last = e
            time.sleep(0.25)
        self.close()
        raise ViewerUnavailable(f"the viewer did not load {self.rrd} within {self.timeout_s:.0f} s ({last})",
                                reason="timeout", field="rrd", value=str(self.rrd))

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Terminate the viewer's process group (the wrapper and the viewer binary it started):
        SIGTERM, then SIGKILL if anything of it is left after 10 s."""
        if self.proc is None:
            return
        pgid = self.proc.pid  # start_new_session: the group id is the wrapper's pid
        try:
            os.killpg(pgid, signal.SIGTERM)
        except ProcessLookupError:
            pass
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            self.proc.poll()  # reap the wrapper, or its zombie keeps the group alive
            if not group_alive(pgid):
                break
            time.sleep(0.1)
        else:
            try:
                os.killpg(pgid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        self.proc.wait(timeout=10)
        self.proc = None

    # ------------------------------------------------------------------ queries
    def state(self):
        return self.client.get_state()

    def view_errors(self) -> list[tuple[str, str]]:
        """(view name, summary) of every error any view of the current blueprint reports at
        the current time cursor (a frame is painted first: reports describe the last paint)."""
        self.client.take_screenshot(max_size=64)
        return [(v.name, r.summary) for v in self.state().views for r in v.reports if r.severity == "error"]

    def set_time(self, timeline: str, *, sequence: int | None = None, duration_s: float | None = None) -> None:
        """Move the time cursor, paused."""
        if sequence is not None:
            self.client.set_time(timeline, sequence=int(sequence), play_state="paused")
        else:
            self.client.set_time(timeline, duration=float(duration_s), play_state="paused")

    def frame_parents(self) -> dict[str, set[str]]:
        """The viewer's own transform graph at the time cursor: child frame → parent frames."""
        parents: dict[str, set[str]] = {}
        for e in self.client.get_transform_graph().get("edges", []):
            parents.setdefault(e["child"], set()).add(e["parent"])
        return parents

    def screenshot(self, path: str | Path, *, timeline: str, sequence: int | None = None,
                   duration_s: float | None = None, palette: bool = False) -> Path:
        """Move the time cursor (paused) and save a PNG of the whole viewer to `path`.

        `palette`: re-save it with a 256-colour palette (no dithering; ~200 KB instead of
        ~650 KB at 1920×1080, text stays sharp), small enough to commit under docs/."""
        path = Path(path).resolve()
        path.parent.mkdir(parents=True, exist_ok=True)
        self.set_time(timeline, sequence=sequence, duration_s=duration_s)
        # one frame for the views to settle (plot bounds follow the data a frame late), then the file
        self.client.take_screenshot(max_size=64)
        self.client.save_screenshot(str(path))  # blocks until the viewer painted and saved it
        if palette:
            from PIL import Image

            with Image.open(path) as im:
                q = im.convert("RGB").quantize(colors=256, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
            q.save(path, optimize=True)
        return path


@dataclass(frozen=True)
class Moment:
    """A point of a recording to look at: `sequence` on a sequence timeline, else `duration_s`."""

    name: str
    timeline: str
    sequence: int | None = None
    duration_s: float | None = None
    caption: str = ""


def mission_moments(stats) -> list[Moment]:
    """Three moments of a mission recorded by `record_mission` (its `RecordStats`):

    * ``approach``: the first trajectory sample of the first predicted success (the arm at
      its pre-grasp pose above the estimate, the goal still grey) on ``sim_time``;
    * ``place``: the same interaction's end state (the part in the goal) on ``interaction``;
    * ``missed_grasp``: the end state of the first predicted missed grasp, else of the first
      failure of any mode, else omitted.

    "Predicted" (prediction status "ok") is preferred so that P(success) is on screen; any
    interaction with the outcome is taken when none was predicted."""
    modes = stats.failure_modes

    def first(ok) -> int | None:
        for pool in (sorted(i for i in modes if i in stats.predicted), sorted(modes)):
            hit = [i for i in pool if ok(modes[i])]
            if hit:
                return hit[0]
        return None

    out = []
    good = first(lambda m: m == "none")
    if good is not None:
        out += [Moment("approach", "sim_time", duration_s=stats.starts_s[good],
                       caption=f"interaction {good}: the arm at its pre-grasp pose above the estimate"),
                Moment("place", "interaction", sequence=good, caption=f"interaction {good}: a successful place")]
    bad = first(lambda m: m == "missed_grasp")
    bad = bad if bad is not None else first(lambda m: m != "none")
    if bad is not None:
        out.append(Moment("missed_grasp" if modes[bad] == "missed_grasp" else f"failure_{modes[bad]}", "interaction",
                          sequence=bad, caption=f"interaction {bad}: {modes[bad].replace('_', ' ')}"))
    return out


def save_screenshots(rrd: str | Path, out_dir: str | Path, moments: list[Moment], *, settle_s: float = 0.0,
                     palette: bool = True, timeout_s: float = 60.0) -> tuple[list[Path], list[tuple[str, str, str]]]:
    """Open `rrd` in a headless viewer and save one PNG per moment into `out_dir`.

    Returns (paths, errors): errors are (moment, view, summary) for every error a view
    reported at that moment (none is the goal). `settle_s` waits once before the first
    screenshot so that the viewer's start-up notifications have faded (cosmetic only)."""
    out_dir = Path(out_dir)
    paths, errors = [], []
    with HeadlessViewer(rrd, timeout_s=timeout_s) as v:
        if settle_s > 0:
            time.sleep(settle_s)
        for m in moments:
            paths.append(v.screenshot(out_dir / f"{m.name}.png", timeline=m.timeline, sequence=m.sequence,
                                      duration_s=m.duration_s, palette=palette))
            errors += [(m.name, view, summary) for view, summary in v.view_errors()]
    return paths, errors
