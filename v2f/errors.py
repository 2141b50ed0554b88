"""Errors that v2f raises for bad input or impossible requests; the CLI prints them in one line."""


class V2FError(Exception):
    """Base of every error the project raises on purpose (bad input, unreachable goal, ...)."""


class ConfigError(V2FError, ValueError):
    """A configuration or name (tool, preset, task) that does not exist or is inconsistent."""


class CommandError(V2FError, ValueError):
    """A robot command that cannot be executed: NaN values, targets outside limits or reach."""


class PerceptionError(V2FError, ValueError):
    """A camera frame no scene can be perceived from: no valid depth, a mismatched camera, a target outside the view."""


class TargetOutsideWorkspaceError(PerceptionError):
    """The point to approach lies outside the perceived workspace: no scene is built for it."""
