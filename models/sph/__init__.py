"""SPH mechanics of the tape (docs/design.md §4, docs/theory/sph.md)."""

from .shell.model import ShellConfig, ShellModel

__all__ = ["ShellConfig", "ShellModel"]
