"""The recorder: every message of a namespace, byte for byte, into an MCAP file Foxglove opens.

:mod:`services.recorder.writer` is the MCAP core (channels, schemas, stamps),
:mod:`services.recorder.service` the Zenoh shell (:func:`record`) and the
throughput benchmark; :mod:`services.inspect` reads and recovers recordings.
"""

from uav_aca.services.recorder.service import FLUSH_PERIOD_S, Recorder, bench_recorder, record
from uav_aca.services.recorder.writer import ExtraType, RecordingWriter, package_versions

__all__ = ["FLUSH_PERIOD_S", "ExtraType", "Recorder", "RecordingWriter", "bench_recorder", "package_versions",
           "record"]
