"""`imrisk up`: the pipeline as separate, supervised OS processes.

Starts, from one JSON config (`ops/configs/up.json`), a router, the recorder, the
predictor and K simulation workers, each as its own process running the same command a
person would run alone (`imrisk router|recorder|predictor|sim-worker ...`). A component
that exits or is killed is restarted (after ``restart_backoff_s``) and catches up: the
recorder re-seeds from its store, the predictor rebuilds from the recorder's history,
a worker rejoins through its liveliness token. Ctrl-C / SIGTERM stops workers, then the
predictor (final metrics), then the recorder (flushes), then the router.

Config keys: ``listen`` (router endpoint, loopback by default), ``store``, ``workers``,
``mission`` (null = all missions: the predictor then rebuilds from every mission's history),
``protocol``, ``zenoh_config`` (a json5 file given to every component, e.g. TLS),
``zenoh_configs`` (per component, overriding it: ``{"router": ..., "recorder": ...,
"predictor": ..., "sim-worker-1": ...}`` or ``"sim-worker"`` for every worker — the
locked-down bus, where each component is its own identity), ``restart_backoff_s``.
"""

from __future__ import annotations

import json
import logging
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from imrisk.schemas.errors import ConfigError
from imrisk.schemas.vocabulary import PROTOCOLS
from imrisk.schemas.keys import check_id

log = logging.getLogger("imrisk.up")

__all__ = ["UpConfig", "Supervisor", "load_up_config"]

_KEYS = {"listen", "store", "workers", "mission", "protocol", "zenoh_config", "zenoh_configs", "restart_backoff_s"}


@dataclass(frozen=True)
class UpConfig:
    listen: str = "tcp/127.0.0.1:7447"
    store: str = "store"
    workers: int = 2
    mission: str | None = None
    protocol: str = "prequential"
    zenoh_config: str | None = None
    restart_backoff_s: float = 0.5
    zenoh_configs: dict | None = None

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
        if self.mission is not None:
            check_id("mission", self.mission)
        if not isinstance(self.listen, str) or "/" not in self.listen:
            raise ConfigError("an endpoint like tcp/127.0.0.1:7447", field="listen", value=self.listen)
        if self.zenoh_configs is not None and not (isinstance(self.zenoh_configs, dict) and all(
                isinstance(k, str) and isinstance(v, str) for k, v in self.zenoh_configs.items())):
            raise ConfigError("a mapping of component name to a zenoh config file", field="zenoh_configs",
                              value=self.zenoh_configs)


def load_up_config(path: str | None, **overrides) -> UpConfig:
    raw: dict = {}
    if path:
        try:
            raw = json.loads(Path(path).read_text())
        except FileNotFoundError:
            raise ConfigError("no such file", field="--config", value=path) from None
        except json.JSONDecodeError as exc:
            raise ConfigError(f"not JSON: {exc}", field="--config", value=path) from None
        if not isinstance(raw, dict):
            raise ConfigError("must be a JSON object", field="--config", value=type(raw).__name__)
        unknown = set(raw) - _KEYS
        if unknown:
            raise ConfigError(f"unknown key (known: {sorted(_KEYS)})", field="config", value=sorted(unknown)[0])
    raw.update({k: v for k, v in overrides.items() if v is not None})
    return UpConfig(**raw)


@dataclass
class Component:
    name: str
    argv: list[str]
    proc: subprocess.Popen | None = None
    restarts: int = 0
    started_at: float = 0.0


class Supervisor:
    def __init__(self, cfg: UpConfig, *, python: str = sys.executable):
        self.cfg = cfg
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
                                         + conn("predictor")))
        for k in range(cfg.workers):
            name = f"sim-worker-{k + 1}"
            self.components.append(Component(name, base + ["sim-worker", "--id", f"sim{k + 1}"] + conn(name)))
        self._stop = threading.Event()

    def _spawn(self, c: Component) -> None:
        c.proc = subprocess.Popen(c.argv, stdout=subprocess.DEVNULL, stdin=subprocess.DEVNULL)
        c.started_at = time.monotonic()
        log.info("started %s (pid %d)", c.name, c.proc.pid)

    def start(self) -> "Supervisor":
        for c in self.components:
            self._spawn(c)
            if c.name == "router":
                time.sleep(0.5)
        return self

    def check(self) -> list[str]:
        """Restart every component that has exited; returns their names."""
        restarted = []
        for c in self.components:
            if c.proc is not None and c.proc.poll() is not None and not self._stop.is_set():
                log.warning("%s exited with %s; restarting", c.name, c.proc.returncode)
                time.sleep(self.cfg.restart_backoff_s)
                c.restarts += 1
                self._spawn(c)
                restarted.append(c.name)
        return restarted

    def run(self) -> int:
        signal.signal(signal.SIGTERM, lambda *_: self._stop.set())
        try:
            while not self._stop.wait(0.2):
                self.check()
        except KeyboardInterrupt:
            pass
        self.stop()
        return 0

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

    def status(self) -> dict:
        return {c.name: {"pid": c.proc.pid if c.proc else None, "alive": bool(c.proc and c.proc.poll() is None),
                         "restarts": c.restarts} for c in self.components}
