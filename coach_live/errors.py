"""Errors a user can cause and fix.  The CLI prints them as one line and exits with code 2.

Every message names the problem and the fix, e.g.
``cannot read 'x.foo': unknown suffix '.foo'; use one of .c3d, .trc, .bvh, .csv, .npz``.
"""


class CoachLiveError(Exception):
    """Base class: a problem with the user's input, configuration or environment (not a bug)."""


class FormatError(CoachLiveError):
    """A file is unknown, corrupt, or holds no usable data."""


class MarkerSetError(CoachLiveError):
    """A marker set is malformed or does not match a file's labels."""


class ConfigError(CoachLiveError):
    """A TOML config has a wrong key, type or value."""


class DecodeError(CoachLiveError):
    """A packet, message or serial frame could not be decoded (counted and dropped by callers)."""


class DeviceError(CoachLiveError):
    """A device is missing, unplugged, or answered unexpectedly."""


class ExpertError(CoachLiveError):
    """A stored expert is missing, corrupt or of an unknown version."""
