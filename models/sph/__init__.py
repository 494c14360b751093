"""SPH mechanics of the tape (DESIGN.md §4)."""

from .tape import ShellConfig, ShellModel

__all__ = ["ShellConfig", "ShellModel"]
