"""Exception types shared by every lipcap subpackage.

Each names a kind of problem a user can act on; messages say which input was
wrong and what was expected.
"""


class LipcapError(Exception):
    """Base class of every error lipcap raises on purpose."""


class InputArrayError(LipcapError, ValueError):
    """An array handed to a vision step has the wrong dtype, shape or is empty."""


class ConfigError(LipcapError, ValueError):
    """A configuration object or file has unknown keys or invalid values."""


class FileFormatError(LipcapError):
    """A file lipcap reads is damaged, of another format or of another version."""


class DatasetError(LipcapError):
    """A folder of frames or masks is unusable (missing, mismatched, empty)."""
