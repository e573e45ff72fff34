"""The raw session file: the rig's HDF5 recording of one session.

Written only by the rig (:class:`RawSessionWriter`); opened read-only by everything else
(:class:`RawSession`). Every group, dataset, attribute and unit is documented in
``docs/raw-session-format.md``. The package's modules:

- :mod:`.tables`: the crash-tolerant append-only table engine;
- :mod:`.layout`: the columns of each table on disk;
- :mod:`.records`: the dataclasses given to the writer and returned by the reader;
- :mod:`.writer`: :class:`RawSessionWriter`;
- :mod:`.reader`: :class:`RawSession`;
- :mod:`.digests`: the checksums of stored rows and files (``/digests``);
- :mod:`.repair`: :func:`repair_session`, a readable copy of a file whose writer failed.

File kinds and format versions are in :mod:`visemecap.file_kinds` (re-exported here).
"""

from visemecap.file_kinds import (
    ANALYSIS_FORMAT,
    HDF5_SIGNATURE,
    RAW_FORMAT,
    RAW_FORMAT_VERSION,
    file_format,
    open_visemecap_file,
)

from .digests import DamagedDataError
from .reader import RawSession
from .records import (
    TAKE_KINDS,
    TAKE_STATUSES,
    Beats,
    CameraInfo,
    Drops,
    Events,
    FinishedTake,
    FrameTable,
    ImageTable,
    Segment,
    SessionMetadata,
    SyncSamples,
    TakeBeats,
    TakeRecord,
    TakeStart,
)
from .repair import RepairReport, repair_session
from .tables import HOST_NS_FILL
from .writer import RawSessionWriter, SessionWriteError

__all__ = [
    "ANALYSIS_FORMAT",
    "HDF5_SIGNATURE",
    "HOST_NS_FILL",
    "RAW_FORMAT",
    "RAW_FORMAT_VERSION",
    "TAKE_KINDS",
    "TAKE_STATUSES",
    "Beats",
    "CameraInfo",
    "DamagedDataError",
    "Drops",
    "Events",
    "FinishedTake",
    "FrameTable",
    "ImageTable",
    "RawSession",
    "RawSessionWriter",
    "RepairReport",
    "Segment",
    "SessionWriteError",
    "SessionMetadata",
    "SyncSamples",
    "TakeRecord",
    "TakeStart",
    "TakeBeats",
    "file_format",
    "open_visemecap_file",
    "repair_session",
]
