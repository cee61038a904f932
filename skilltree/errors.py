"""The project's user-facing error type.

Anything a user can cause (a bad dataset, a config that does not match an artifact, a missing
input) raises `SkillTreeError` with a one-line message; the CLI prints it and exits non-zero
instead of showing a traceback.
"""


class SkillTreeError(Exception):
    """A user-facing failure whose message is one line that names the file, episode and field."""


class DatasetError(SkillTreeError):
    """A dataset that cannot be read or fails validation."""


class ArtifactError(SkillTreeError):
    """A run-directory artifact that is missing, corrupt, or belongs to another configuration."""


class EnvWorkerError(SkillTreeError):
    """An environment worker process died, raised or stopped answering
    (`skilltree.envs.parallel`)."""
