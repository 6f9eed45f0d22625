"""The model-key flags of the commands that bring outside poses in (``ingest``, ``ros-bridge``)."""

from __future__ import annotations

import argparse

from imrisk.schemas.vocabulary import DEFAULT_CONFIG_KEY, DEFAULT_OBJECT_KEY, DEFAULT_TASK_KEY


def add_model_key_args(p: argparse.ArgumentParser) -> None:
    """``--object``, ``--task``, ``--config-key``: the (object, task, configuration) the
    detections are of; outcomes are learned per such key (paper 5.4)."""
    p.add_argument("--object", default=DEFAULT_OBJECT_KEY, help=f"object key (default {DEFAULT_OBJECT_KEY})")
    p.add_argument("--task", default=DEFAULT_TASK_KEY, help=f"task key (default {DEFAULT_TASK_KEY})")
    p.add_argument("--config-key", default=DEFAULT_CONFIG_KEY,
                   help=f"configuration key of the model (default {DEFAULT_CONFIG_KEY})")
