"""Shared base of the visemecap rooms: version, user-facing errors, CLI plumbing, paths.

Every room (``rig``, ``calibration``, ``toolkit``, ``simulators``) may import this package;
it imports none of them.
"""

from importlib import metadata as _metadata

try:
    __version__ = _metadata.version("visemecap")
except _metadata.PackageNotFoundError:  # running from a checkout without installing
    __version__ = "0.0.0+unknown"
