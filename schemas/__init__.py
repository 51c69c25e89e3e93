"""Floor 1 of uav-aca: message Structs, the key-expression registry, config
and encounter inputs, and Foxglove-safe JSON Schemas.

Imports only msgspec and the standard library.
"""

from schemas.encounter import (
    Encounter,
    EncounterError,
    KinematicState,
    decode_encounter,
    encounter_id,
)
from schemas.jsonschema import (
    INPUT_TYPES,
    check_foxglove_schema,
    foxglove_schema,
    write_schemas,
)
from schemas.messages import (
    ANGLE_SENSORS,
    COMMAND_MODES,
    MESSAGE_TYPES,
    SENSORS,
    THREAT_CLEAR,
    THREAT_CONFLICT,
    THREAT_EMERGENCY,
    THREAT_PROXIMATE,
    TRACK_STATUSES,
    Assessment,
    AvoidanceCommand,
    ConflictAssessment,
    Detection,
    Detections,
    Header,
    Track,
    Tracks,
    VehicleState,
)
from schemas.scenario import (
    Cylinder,
    GuidanceConfig,
    ReserveDesign,
    Scenario,
    ScenarioError,
    Separation,
    Sphere,
    VehicleLimits,
    VehicleSpec,
    Volume,
    check_finite,
    load_scenario,
)
from schemas.topics import (
    DEFAULT_NAMESPACE,
    TOPICS,
    KeyParts,
    Topic,
    all_keys,
    get_topic,
    key,
    parse_key,
    split_key,
    validate_chunk,
    wildcard,
)

__all__ = [
    # messages
    "ANGLE_SENSORS",
    "COMMAND_MODES",
    "MESSAGE_TYPES",
    "SENSORS",
    "THREAT_CLEAR",
    "THREAT_CONFLICT",
    "THREAT_EMERGENCY",
    "THREAT_PROXIMATE",
    "TRACK_STATUSES",
    "Assessment",
    "AvoidanceCommand",
    "ConflictAssessment",
    "Detection",
    "Detections",
    "Header",
    "Track",
    "Tracks",
    "VehicleState",
    # topics
    "DEFAULT_NAMESPACE",
    "TOPICS",
    "KeyParts",
    "Topic",
    "all_keys",
    "get_topic",
    "key",
    "parse_key",
    "split_key",
    "validate_chunk",
    "wildcard",
    # scenario
    "Cylinder",
    "GuidanceConfig",
    "ReserveDesign",
    "Scenario",
    "ScenarioError",
    "Separation",
    "Sphere",
    "VehicleLimits",
    "VehicleSpec",
    "Volume",
    "check_finite",
    "load_scenario",
    # encounter
    "Encounter",
    "EncounterError",
    "KinematicState",
    "decode_encounter",
    "encounter_id",
    # JSON Schema
    "INPUT_TYPES",
    "check_foxglove_schema",
    "foxglove_schema",
    "write_schemas",
]
