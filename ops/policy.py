"""Decision policies from a JSON file.

    {"default": {"consequence_cost": 100, "proceed_below": 0.3, "abort_above": 0.6},
     "pick_place_x20cm_rz90": {"consequence_cost": 500, "proceed_below": 0.2, "abort_above": 0.5}}

Keys other than "default" are a model key (``object/task/config``) or a task key; the
thresholds are on P(failure). A bad file raises ConfigError naming the key and value.
"""

from __future__ import annotations

import json
from pathlib import Path

from imrisk.consumers.core.decision import CostPolicy
from imrisk.consumers.core.predictor import DEFAULT_POLICY
from imrisk.schemas.errors import ConfigError, ImriskError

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
        if not isinstance(v, dict) or set(v) != {"consequence_cost", "proceed_below", "abort_above"}:
            raise ConfigError("needs exactly consequence_cost, proceed_below, abort_above", field=f"policy[{key}]", value=v)
        try:
            policies[key] = CostPolicy(**v)
        except ImriskError as err:
            raise ConfigError(str(err), field=f"policy[{key}].{err.field}", value=err.value) from None
    return policies.pop("default", DEFAULT_POLICY), policies
