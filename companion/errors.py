"""The companion's one error tree, so a caller can catch by meaning, not by module.

``CompanionError`` is the root. ``ConfigError`` is a bad configuration value (raised at
start, naming the dotted key), ``ConfigFileError`` a config file that cannot be read;
``DriverError`` is anything a sensor driver reports: ``DriverConfigError`` (a driver
setting out of range, at construction), ``DeviceTimeout`` (the device went silent),
``ProtocolError`` (bytes that are not the protocol); ``LinkError`` is the MAVLink link.
The classes that were ``ValueError`` before keep that base as well, so existing
``except ValueError`` callers keep working.
"""

from __future__ import annotations


class CompanionError(Exception):
    """Root of every error the companion raises on purpose."""


class ConfigError(CompanionError, ValueError):
    """A config value is missing, of the wrong type or out of its allowed range.

    ``key`` is the dotted path (e.g. ``sensors[1].fov_deg``) so the message points at the
    exact line an integrator must fix.
    """

    def __init__(self, key: str, value: object, allowed: str) -> None:
        self.key = key
        self.value = value
        self.allowed = allowed
        super().__init__(f"config key '{key}' = {value!r} is invalid: allowed {allowed}")


class ConfigFileError(ConfigError):
    """The config file itself cannot be read as YAML: missing, a directory, not UTF-8 text,
    empty, or not YAML. ``key`` is the path; the message is ``path: problem``."""

    def __init__(self, path: object, problem: str) -> None:
        super().__init__(str(path), problem, "a readable UTF-8 YAML file")
        self.args = (f"{path}: {problem}",)


class DriverError(CompanionError):
    """A sensor driver could not do its job."""


class DriverConfigError(DriverError, ValueError):
    """A driver setting (constructor argument or probe flag) is out of its allowed range."""


class DeviceTimeout(DriverError, TimeoutError):  # noqa: N818 (the name the issue gives)
    """The device stopped answering within the driver's timeout."""


class ProtocolError(DriverError, ValueError):
    """Bytes from the device that are not the protocol (a codec's typed complaint)."""


class LinkError(CompanionError):
    """The MAVLink link: a bad endpoint, or a transport that failed."""
