"""imrisk.schemas — the wire contract.

Event values (frozen dataclasses), their Arrow schemas, encode/decode with validation,
key expressions, and the project's error types. Documented for integrators in
schemas/README.md.
"""

from .codec import MEDIA_TYPE, SUPPORTED_VERSIONS, arrow_schema, check_covariance, decode, decode_one, encode, from_table, to_table, validate_table
from .errors import BusError, ConfigError, ImriskError, SchemaError, StoreError
from .events import (
    EVENT_TYPES, EXPERT_NAMES, JOINTS, POSE_NAMES, SCHEMA_VERSION, SIGMA_NAMES, Alert, DeadLetter, Detection, Event, Gap,
    Metrics, Outcome, Plan, Pose, Prediction, Trajectory, Twin, TWIN_EXPERT, TWIN_STATUSES, now_ns,
)
from .keys import EVENT_KINDS, EventKey, check_id, event_key, health_key, history_key, mission_events, parse_event_key, rank_key
