"""Errors that Gossamer reports to its users."""


class GossamerError(Exception):
    """Base class of every error Gossamer raises on purpose."""


class CaseError(GossamerError):
    """A case or sweep file is refused before anything is computed or written.

    The message names the file, the key and the fix, in one line.
    """

    def __init__(self, source: str, key: str, problem: str, fix: str):
        self.source, self.key, self.problem, self.fix = source, key, problem, fix
        where = f"{source}: " if source else ""
        at = f"[{key}] " if key else ""
        super().__init__(f"{where}{at}{problem}. Fix: {fix}")


class PluginError(GossamerError):
    """A plugin is missing, fails to import or breaks its contract."""


class RunFailure(GossamerError):
    """A run stopped before t_end (no convergence above dt_min, non-finite state)."""
