"""One exception root for the project.

Subclasses also inherit the matching builtin, so callers can catch either
(``except ConfigError`` or ``except ValueError``), as python-can does.
"""

from __future__ import annotations


class HilError(Exception):
    """Root of every error raised by hil-runtime and sim-ecu."""


class ConfigError(HilError, ValueError):
    """A configuration file, override or scenario is invalid.

    ``str(err)`` is one line per problem, each naming the file, the dotted key
    and the reason, e.g. ``configs/gearbox.yaml: observer.type: unknown
    observer 'ekff'; valid: ekf, ekf_filterpy, kf``.
    """

    def __init__(self, problems: list[str] | str):
        if isinstance(problems, str):
            problems = [problems]
        self.problems = list(problems)
        super().__init__("\n".join(self.problems))


class PluginError(HilError, LookupError):
    """An unknown plugin name, or a plugin that cannot be imported."""


class CodecError(HilError, ValueError):
    """A frame could not be encoded or decoded."""


class BusError(HilError, OSError):
    """The CAN bus could not be opened or failed."""
