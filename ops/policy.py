"""Decision policies from a JSON file.

    {"default": {"consequence_cost": 100, "proceed_below": 0.3, "abort_above": 0.6},
     "pick_place_x20cm_rz90": {"consequence_cost": 500, "proceed_below": 0.2, "abort_above": 0.5}}

Keys other than "default" are a model key (``object/task/config``) or a task key; the
thresholds are on P(failure). A bad file raises ConfigError naming the key and value:
an unknown field inside a policy names the nearest valid one (``"proceed_bellow"`` → did
you mean ``proceed_below``?), a missing one is named, and a top-level key that is not
``default`` but spelled almost like it (``"defualt"``: difflib ratio ≥ 0.75) is refused as
a typo rather than silently taken for a task key no detection will ever have.
"""

from __future__ import annotations

import difflib
import json
from pathlib import Path

from imrisk.consumers.core.decision import CostPolicy
from imrisk.consumers.core.predictor import DEFAULT_POLICY
from imrisk.schemas.errors import ConfigError, ImriskError, SchemaError
from imrisk.schemas.keys import check_id

__all__ = ["load_policies"]


def load_policies(path: str | None) -> tuple[CostPolicy, dict[str, CostPolicy]]:
    if path is None:
        return DEFAULT_POLICY, {}
    p = Path(path)
    try:
        raw = json.loads(p.read_text())
    except FileNotFoundError:
        raise ConfigError("no such file", field="--policy", value=str(p)) from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"not JSON: {exc}", field="--policy", value=str(p)) from None
    if not isinstance(raw, dict):
        raise ConfigError("must be a JSON object of policies", field="--policy", value=type(raw).__name__)
    policies: dict[str, CostPolicy] = {}
    for key, v in raw.items():
        _check_key(key)
        if not isinstance(v, dict):
            raise ConfigError(f"must be an object with {', '.join(FIELDS)}", field=f"policy[{key}]", value=v)
        for name in v:
            if name not in FIELDS:
                near = difflib.get_close_matches(name, FIELDS, n=1, cutoff=0.5)
                hint = f"; did you mean {near[0]!r}?" if near else ""
                raise ConfigError(f"unknown field{hint} (valid: {', '.join(FIELDS)})", reason="unknown_key",
                                  field=f"policy[{key}]", value=name)
        missing = [n for n in FIELDS if n not in v]
        if missing:
            raise ConfigError(f"missing {', '.join(missing)} (needs exactly {', '.join(FIELDS)})", reason="missing_key",
                              field=f"policy[{key}]", value=sorted(v))
        try:
            policies[key] = CostPolicy(**v)
        except ImriskError as err:
            raise ConfigError(str(err), field=f"policy[{key}].{err.field}", value=err.value) from None
    return policies.pop("default", DEFAULT_POLICY), policies


FIELDS = ("consequence_cost", "proceed_below", "abort_above")


def _check_key(key: str) -> None:
    """"default", a model key object/task/config, or a task key; not a near-miss of "default"."""
    if key == "default":
        return
    if difflib.SequenceMatcher(None, key.lower(), "default").ratio() >= 0.75:
        raise ConfigError("unknown key; did you mean 'default'? (other keys are a model key object/task/config "
                          "or a task key)", reason="unknown_key", field="policy", value=key)
    try:
        for part in key.split("/") if key.count("/") == 2 else [key]:
            check_id("policy key", part)
    except SchemaError:
        raise ConfigError("must be 'default', a model key object/task/config or a task key", reason="bad_key",
                          field="policy", value=key) from None
