"""`imrisk up`: the pipeline as separate, supervised OS processes.

Starts, from one JSON config (`ops/configs/up.json`), a router, the recorder, the
predictor and K simulation workers, each as its own process running the same command a
person would run alone (`imrisk router|recorder|predictor|sim-worker ...`). Ctrl-C /
SIGTERM (explicit handlers: a supervisor started with ``&`` from a script inherits SIGINT
ignored) stops workers, then the predictor (final metrics), then the recorder (flushes),
then the router.

Before anything starts: the router's TCP port must be free (else ``BusError(reason=
"port_in_use")``, nothing started: other components would connect to whoever owns it)
and the store must be a directory that can be created (``StoreError``). Then the router
starts alone and the others only once it listens (or it exits: the supervisor stops
with its last error).

Restarts (systemd's ``Restart=`` with ``StartLimitBurst``/``StartLimitIntervalSec`` as
the model): a component that exits is restarted after ``restart_backoff_s``, doubling
with each consecutive failure up to ``restart_backoff_max_s`` (a run longer than
``stable_s`` resets the doubling). It catches up: the recorder re-seeds from its store,
the predictor rebuilds from the recorder's history, a worker rejoins through its
liveliness token. A component that exits ``start_limit_burst`` times within
``start_limit_interval_s`` is not restarted again: the supervisor stops everything and
`run` returns 1, `gave_up` naming the component and the last line it wrote to stderr.
Each component's stderr is forwarded to the supervisor's, prefixed ``[name]``.

Config keys: ``listen`` (router endpoint, loopback by default), ``store``, ``workers``,
``mission`` (null = all missions: the predictor then rebuilds from every mission's history),
``protocol``, ``zenoh_config`` (a json5 file given to every component, e.g. TLS),
``zenoh_configs`` (per component, overriding it: ``{"router": ..., "recorder": ...,
"predictor": ..., "sim-worker-1": ...}`` or ``"sim-worker"`` for every worker — the
locked-down bus, where each component is its own identity), ``restart_backoff_s``,
``restart_backoff_max_s``, ``stable_s``, ``start_limit_burst``, ``start_limit_interval_s``.
An unknown key is a ConfigError naming it and the nearest known one.
"""

from __future__ import annotations

import collections
import contextlib
import difflib
import json
import logging
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Callable

from imrisk.schemas.errors import BusError, ConfigError
from imrisk.schemas.vocabulary import PROTOCOLS
from imrisk.schemas.keys import check_id

log = logging.getLogger("imrisk.up")

__all__ = ["UpConfig", "Supervisor", "load_up_config", "unknown_key_error", "check_port_free"]


def unknown_key_error(key: str, known, where: str) -> ConfigError:
    """ConfigError for an unknown config key, naming it and the nearest known key."""
    near = difflib.get_close_matches(key, sorted(known), n=1, cutoff=0.5)
    hint = f"; did you mean {near[0]!r}?" if near else ""
    return ConfigError(f"unknown key{hint} (known: {', '.join(sorted(known))})", reason="unknown_key",
                       field=where, value=key)


@dataclass(frozen=True)
class UpConfig:
    listen: str = "tcp/127.0.0.1:7447"
    store: str = "store"
    workers: int = 2
    mission: str | None = None
    protocol: str = "prequential"
    zenoh_config: str | None = None
    restart_backoff_s: float = 0.5
    restart_backoff_max_s: float = 30.0
    stable_s: float = 10.0
    start_limit_burst: int = 5
    start_limit_interval_s: float = 60.0
    zenoh_configs: dict | None = None
    twin: bool = False  # the predictor runs with --twin (drive missions with `mission run --connect ... --twin K`)

    def config_for(self, component: str) -> str | None:
        """The zenoh config file of one component (``sim-worker-2`` falls back to
        ``sim-worker``, then to ``zenoh_config``)."""
        per = self.zenoh_configs or {}
        return per.get(component) or (per.get("sim-worker") if component.startswith("sim-worker") else None) \
            or self.zenoh_config

    def __post_init__(self):
        if not isinstance(self.workers, int) or not 0 <= self.workers <= 64:
            raise ConfigError("must be a whole number 0..64", field="workers", value=self.workers)
        if self.protocol not in PROTOCOLS:
            raise ConfigError("must be prequential or live", field="protocol", value=self.protocol)
        if not isinstance(self.twin, bool):
            raise ConfigError("must be true or false", field="twin", value=self.twin)
        if self.mission is not None:
            check_id("mission", self.mission)
        if not isinstance(self.listen, str) or "/" not in self.listen:
            raise ConfigError("an endpoint like tcp/127.0.0.1:7447", field="listen", value=self.listen)
        if not isinstance(self.store, str) or not self.store:
            raise ConfigError("a directory path", field="store", value=self.store)
        for name in ("restart_backoff_s", "restart_backoff_max_s", "stable_s", "start_limit_interval_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v <= 86400:
                raise ConfigError("must be a number of seconds 0..86400", field=name, value=v)
        if isinstance(self.start_limit_burst, bool) or not isinstance(self.start_limit_burst, int) \
                or not 1 <= self.start_limit_burst <= 1000:
            raise ConfigError("must be a whole number 1..1000", field="start_limit_burst", value=self.start_limit_burst)
        if self.zenoh_configs is not None and not (isinstance(self.zenoh_configs, dict) and all(
                isinstance(k, str) and isinstance(v, str) for k, v in self.zenoh_configs.items())):
            raise ConfigError("a mapping of component name to a zenoh config file", field="zenoh_configs",
                              value=self.zenoh_configs)


_KEYS = {f.name for f in fields(UpConfig)}


def load_up_config(path: str | None, **overrides) -> UpConfig:
    raw: dict = {}
    if path:
        try:
            raw = json.loads(Path(path).read_text())
        except (FileNotFoundError, IsADirectoryError, NotADirectoryError):
            raise ConfigError("no such file", field="--config", value=path) from None
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ConfigError(f"not JSON: {exc}", field="--config", value=path) from None
        except OSError as exc:
            raise ConfigError(f"cannot be read: {exc.strerror}", field="--config", value=path) from None
        if not isinstance(raw, dict):
            raise ConfigError("must be a JSON object", field="--config", value=type(raw).__name__)
        for key in raw:
            if key not in _KEYS:
                raise unknown_key_error(key, _KEYS, "config")
    raw.update({k: v for k, v in overrides.items() if v is not None})
    return UpConfig(**raw)


def _tcp_host_port(endpoint: str) -> tuple[str, int] | None:
    """``tcp/HOST:PORT`` → (host, port); None for other protocols (not checked)."""
    proto, _, addr = endpoint.partition("/")
    if proto != "tcp" or ":" not in addr:
        return None
    host, _, port = addr.rpartition(":")
    host = host.strip("[]")
    try:
        return host, int(port.split("#")[0])
    except ValueError:
        raise ConfigError("an endpoint like tcp/127.0.0.1:7447", field="listen", value=endpoint) from None


def check_port_free(endpoint: str) -> None:
    """BusError(reason="port_in_use") if the router could not listen on `endpoint`."""
    hp = _tcp_host_port(endpoint)
    if hp is None:
        return
    host, port = hp
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # like zenoh: TIME_WAIT is no obstacle
        try:
            s.bind((host, port))
        except OSError as exc:
            raise BusError(f"the router cannot listen there: {exc.strerror} (another router or process owns it?)",
                           reason="port_in_use", field="listen", value=endpoint) from None


def _listening(endpoint: str) -> bool:
    hp = _tcp_host_port(endpoint)
    if hp is None:
        return True
    try:
        with socket.create_connection(hp, timeout=0.2):
            return True
    except OSError:
        return False


def check_store_dir(store: str) -> None:
    """StoreError if `store` is not, and cannot be made, a writable directory."""
    from imrisk.storage.layout import store_dir
    store_dir(store, create=True, field="store")


@dataclass
class Component:
    name: str
    argv: list[str]
    proc: subprocess.Popen | None = None
    restarts: int = 0
    started_at: float = 0.0
    failures: collections.deque = field(default_factory=collections.deque)  # exit times in the window
    consecutive: int = 0
    restart_at: float | None = None
    last_error: str = ""
    last_exit: int | None = None
    _reader: threading.Thread | None = None


class Supervisor:
    """Starts and restarts the components (see the module docstring). `clock` and
    `sleep` are injectable for tests of the pure restart arithmetic."""

    def __init__(self, cfg: UpConfig, *, python: str = sys.executable, clock=time.monotonic,
                 stderr=None):
        self.cfg = cfg
        self.clock = clock
        self.stderr = stderr if stderr is not None else sys.stderr
        base = [python, "-m", "imrisk.ops.cli"]
        def zc(name):
            f = cfg.config_for(name)
            return ["--zenoh-config", f] if f else []

        def conn(name):
            return ["--connect", cfg.listen] + zc(name)
        mission = ["--mission", cfg.mission] if cfg.mission else []
        self.components = [Component("router", base + ["router", "--listen", cfg.listen] + zc("router"))]
        self.components.append(Component("recorder", base + ["recorder", "--store", cfg.store] + mission + conn("recorder")))
        self.components.append(Component("predictor", base + ["predictor", "--protocol", cfg.protocol] + mission
                                         + (["--twin"] if cfg.twin else []) + conn("predictor")))
        for k in range(cfg.workers):
            name = f"sim-worker-{k + 1}"
            self.components.append(Component(name, base + ["sim-worker", "--id", f"sim{k + 1}"] + conn(name)))
        self._stop = threading.Event()
        self._out_lock = threading.Lock()
        self.gave_up: str | None = None

    def _spawn(self, c: Component) -> None:
        c.proc = subprocess.Popen(c.argv, stdout=subprocess.DEVNULL, stdin=subprocess.DEVNULL,
                                  stderr=subprocess.PIPE, text=True, errors="replace")
        c.started_at = self.clock()
        c.restart_at = None
        c._reader = threading.Thread(target=self._forward, args=(c, c.proc), name=f"up-{c.name}-stderr", daemon=True)
        c._reader.start()
        log.info("started %s (pid %d)", c.name, c.proc.pid)

    def _forward(self, c: Component, proc: subprocess.Popen) -> None:
        """Copy a component's stderr to ours, prefixed, remembering its last line."""
        for line in proc.stderr:
            line = line.rstrip("\n")
            if line.strip():
                c.last_error = line.strip()
            with self._out_lock:
                try:
                    self.stderr.write(f"[{c.name}] {line}\n")
                    self.stderr.flush()
                except (OSError, ValueError):
                    pass

    def start(self, router_timeout_s: float = 20.0) -> "Supervisor":
        """Check the port and the store, start the router, wait until it listens, start
        the rest. BusError/StoreError (nothing left running) if any of it fails."""
        check_port_free(self.cfg.listen)
        check_store_dir(self.cfg.store)
        router, rest = self.components[0], self.components[1:]
        self._spawn(router)
        deadline = time.monotonic() + router_timeout_s
        while not _listening(self.cfg.listen) and not self._stop.is_set():  # (a signal: run stops them)
            if router.proc.poll() is not None or time.monotonic() > deadline:
                self._reap(router)
                why = router.last_error or f"exit code {router.proc.returncode}"
                self.stop()
                raise BusError(f"the router did not start: {why}", reason="router_failed", field="listen",
                               value=self.cfg.listen)
            time.sleep(0.05)
        for c in rest:
            if self._stop.is_set():
                break
            self._spawn(c)
        return self

    def _reap(self, c: Component) -> None:
        if c.proc is not None:
            try:
                c.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                pass
        if c._reader is not None:
            c._reader.join(timeout=2)  # its last stderr line is in

    def backoff_s(self, consecutive: int) -> float:
        """Delay before restart number `consecutive` (1, 2, ...) of a failing streak."""
        return min(self.cfg.restart_backoff_s * 2 ** max(0, consecutive - 1), self.cfg.restart_backoff_max_s)

    def _router_up(self) -> bool:
        router = self.components[0]
        return router.proc is not None and router.proc.poll() is None and _listening(self.cfg.listen)

    def check(self) -> list[str]:
        """One supervision step: note components that exited, restart those whose
        backoff has passed (returns their names), and give up when one reached the start
        limit (`gave_up` is set, nothing more is restarted; `run` then stops all).

        The others depend on the router (like systemd's ``Requires=``): while it is down
        they are not restarted, and an exit of theirs then does not count toward their
        start limit (they cannot open a session without it)."""
        if self._stop.is_set() or self.gave_up:
            return []
        now = self.clock()
        restarted = []
        router_up: bool | None = None  # asked at most once per step, only when needed
        for c in self.components:
            if c.proc is None:
                continue
            if c.restart_at is None and c.proc.poll() is not None:
                self._reap(c)
                c.last_exit = c.proc.returncode
                if c is not self.components[0]:
                    router_up = self._router_up() if router_up is None else router_up
                    if not router_up:  # not its own failure: wait for the router, count nothing
                        c.restart_at = now + self.cfg.restart_backoff_s
                        log.warning("%s exited with %s while the router is down; restart once it is up",
                                    c.name, c.last_exit)
                        continue
                c.consecutive = 1 if now - c.started_at >= self.cfg.stable_s else c.consecutive + 1
                c.failures.append(now)
                while c.failures and now - c.failures[0] > self.cfg.start_limit_interval_s:
                    c.failures.popleft()
                if len(c.failures) >= self.cfg.start_limit_burst:
                    self.gave_up = (f"{c.name} exited {len(c.failures)} times within "
                                    f"{self.cfg.start_limit_interval_s:g} s (start limit), last with code "
                                    f"{c.last_exit}: {c.last_error or '(no error output)'}")
                    log.error("giving up: %s", self.gave_up)
                    return restarted
                c.restart_at = now + self.backoff_s(c.consecutive)
                log.warning("%s exited with %s; restart %d in %.1f s", c.name, c.last_exit, c.consecutive,
                            c.restart_at - now)
            if c.restart_at is not None and now >= c.restart_at:
                if c is not self.components[0]:
                    router_up = self._router_up() if router_up is None else router_up
                    if not router_up:
                        continue
                c.restarts += 1
                self._spawn(c)
                restarted.append(c.name)
        return restarted

    @contextlib.contextmanager
    def stop_on_signals(self):
        """From here on SIGINT/SIGTERM only ask this supervisor to stop (main thread). Held
        around `start` too: a KeyboardInterrupt raised inside ``subprocess.Popen`` would
        leave the child it was starting running, unknown to `stop`."""
        stop = lambda *_: self._stop.set()  # noqa: E731
        prev = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            yield self
        finally:
            for s, h in prev.items():
                signal.signal(s, h)

    def run(self, on_ready: Callable[[], None] | None = None) -> int:
        """Supervise until SIGINT/SIGTERM (0) or a component reaches its start limit (1).
        ``on_ready`` is called once the signal handlers are in place (a "ready" line printed
        before them would let a prompt Ctrl-C stop this process without its children)."""
        with self.stop_on_signals():
            try:
                if on_ready is not None and not self._stop.is_set():
                    on_ready()
                while not self._stop.wait(0.1):
                    self.check()
                    if self.gave_up:
                        break
            finally:
                self.stop()
        return 1 if self.gave_up else 0

    def stop(self) -> None:
        self._stop.set()
        order = [c for c in self.components if c.name.startswith("sim-worker")] + \
                [c for c in self.components if c.name in ("predictor", "recorder", "router")]
        for c in order:
            if c.proc is not None and c.proc.poll() is None:
                c.proc.send_signal(signal.SIGTERM)
                try:
                    c.proc.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    c.proc.kill()
                    c.proc.wait()
        for c in order:
            if c._reader is not None:
                c._reader.join(timeout=2)

    def status(self) -> dict:
        return {c.name: {"pid": c.proc.pid if c.proc else None, "alive": bool(c.proc and c.proc.poll() is None),
                         "restarts": c.restarts} for c in self.components}
