"""What the whole-mission tests read back from a store (a helper module, not a test file)."""

from __future__ import annotations

from imrisk.storage import connect, query
from imrisk.storage.segments import stored_streams


def outcomes_stored(store, mission) -> int:
    """Outcome rows durable in the store so far (0 before the store exists)."""
    if not store.exists():
        return 0
    return sum(c.count for c in stored_streams(store, mission).values() if c.stream.split("/")[1] == "outcome")


def predictions_by_interaction(store, mission) -> dict[int, set]:
    """interaction_id -> the set of (p_success, p_failure, model_version, status) stored for it,
    every copy kept (dedupe off), so that a test can assert exactly one per interaction."""
    rows = query(connect(store, dedupe=False), f"SELECT interaction_id, p_success, p_failure, model_version, status "
                                               f"FROM predictions WHERE mission_id = '{mission}'").to_pylist()
    out: dict[int, set] = {}
    for r in rows:
        out.setdefault(r["interaction_id"], set()).add((r["p_success"], r["p_failure"], r["model_version"], r["status"]))
    return out
