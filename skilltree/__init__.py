"""skilltree: explainable skill-based reinforcement learning (SkillTree, AAAI 2025, and beyond).

Importing the package registers the built-in Gymnasium environments.
"""

__version__ = "0.1.0"

from skilltree import envs as _envs  # noqa: F401,E402  (registers MiniKitchen ids)
