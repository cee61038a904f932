"""skilltree: explainable skill-based reinforcement learning (SkillTree, AAAI 2025, and beyond).

Importing the package registers the built-in Gymnasium environments; `skilltree.load(path)`
opens a finished run (`skilltree.api`), imported on first use so that `import skilltree` stays
light.
"""

from typing import Any

__version__ = "0.1.0"

from skilltree import envs as _envs  # noqa: F401,E402  (registers the environment ids)

_API = ("load", "Run", "Skill", "Explanation", "Results")


def __getattr__(name: str) -> Any:
    if name in _API:
        from skilltree import api  # the API needs torch and every stage: load it on demand

        return getattr(api, name)
    raise AttributeError(f"module 'skilltree' has no attribute {name!r}")
