"""Floor 1 of uav-aca: message Structs, the key-expression registry, config
and encounter inputs, and Foxglove-safe JSON Schemas.

Imports only msgspec and the standard library. Each submodule declares its
public names in its own ``__all__``; this package re-exports them all.
"""

from schemas import encounter, health, jsonschema, messages, scenario, stamp, topics, validate
from schemas.encounter import *  # noqa: F401,F403
from schemas.health import *  # noqa: F401,F403
from schemas.jsonschema import *  # noqa: F401,F403
from schemas.messages import *  # noqa: F401,F403
from schemas.scenario import *  # noqa: F401,F403
from schemas.stamp import *  # noqa: F401,F403
from schemas.validate import *  # noqa: F401,F403
from schemas.topics import *  # noqa: F401,F403

__all__ = [*messages.__all__, *health.__all__, *topics.__all__, *scenario.__all__, *encounter.__all__, *jsonschema.__all__,
           *stamp.__all__, *validate.__all__]
