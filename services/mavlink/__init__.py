"""The MAVLink edge: an autopilot's vehicle as the stack's own vehicle, its ADS-B traffic as detections.

:mod:`.codec` holds every MAVLink scale, sign and frame conversion (pure functions); :mod:`.edge` is the
service (a pure core and the shell that owns the link); :mod:`.recording` records the link to MCAP, decoded
and raw, and :mod:`.replay` reruns the core on a recording; :mod:`.autopilot` is a small autopilot for tests.
"""
