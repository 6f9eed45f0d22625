"""The project's error types: one root, values in the message.

Every boundary (bus payloads, files, CLI arguments, configs) raises a subclass of
`ImriskError` that names *what* was wrong (`field`), *which value* and a short machine
`reason` used as the counter key (e.g. ``rejects{reason="negative_sigma"}``).
"""

from __future__ import annotations

import json
import os
from typing import Any

__all__ = ["ImriskError", "SchemaError", "ConfigError", "StoreError", "BusError", "json_object"]


def _short(value: Any, limit: int = 80) -> str:
    """The value's repr for a one-line message: a path or a string up to 240 characters
    whole (the end of a path is what names the file), anything longer cut in the middle."""
    text = repr(str(value) if isinstance(value, os.PathLike) else value)
    if isinstance(value, (str, os.PathLike)):
        limit = 240
    if len(text) <= limit:
        return text
    keep = (limit - 3) // 2
    return text[:keep] + "..." + text[-keep:]


class ImriskError(Exception):
    """Root of every error imrisk raises on purpose.

    Attributes:
        reason: a stable snake_case code, the key under which the error is counted.
        field: the field, option or path at fault ("" when the whole input is at fault).
        value: the offending value (kept as given; the message shows a shortened repr).
        message: what is wrong, without the reason/field prefix of ``str(err)``.
    """

    reason: str = "error"

    def __init__(self, message: str, *, reason: str | None = None, field: str = "", value: Any = None):
        if reason is not None:
            self.reason = reason
        self.field = field
        self.value = value
        self.message = message
        detail = f"{field}={_short(value)}: " if field else ""
        super().__init__(f"[{self.reason}] {detail}{message}")


class SchemaError(ImriskError):
    """A payload or record does not satisfy the wire contract (see schemas/README.md).

    Reasons: not_arrow, unknown_kind, unknown_version, missing_field, wrong_type,
    invalid_arrow, null, non_finite, negative_sigma, non_unit_quaternion,
    out_of_range, bad_key, not_symmetric, empty.
    """

    reason = "schema"


class ConfigError(ImriskError):
    """A configuration file or command-line argument is not acceptable."""

    reason = "config"


class StoreError(ImriskError):
    """The store (Parquet segments, MCAP recordings, snapshots) cannot be read or written."""

    reason = "store"


class BusError(ImriskError):
    """The zenoh bus cannot be opened or used as configured."""

    reason = "bus"


def json_object(raw: bytes, *, reason: str, field: str) -> dict:
    """A small JSON control payload (a cache head, an ack) → its object, or SchemaError
    with `reason` naming `field` and the first bytes (not JSON) or the type (not an object)."""
    try:
        doc = json.loads(raw)
    except (ValueError, UnicodeDecodeError):
        raise SchemaError("not JSON", reason=reason, field=field, value=bytes(raw[:32])) from None
    if not isinstance(doc, dict):
        raise SchemaError("must be a JSON object", reason=reason, field=field, value=type(doc).__name__)
    return doc
