"""Electromagnetics: PEEC loop-current model of the REBCO sheet (docs/design.md §5, docs/theory/peec.md).

>>> from rebcosim.models.peec import PeecModel, PeecConfig, FieldHistory, KimCriticalCurrent
"""

from .critical_current import ConstantCriticalCurrent, KimCriticalCurrent
from .field import FieldHistory
from .loops import LoopSystem, loop_system
from .model import PeecConfig, PeecModel, StepReport

__all__ = [
    "PeecModel",
    "PeecConfig",
    "StepReport",
    "FieldHistory",
    "KimCriticalCurrent",
    "ConstantCriticalCurrent",
    "LoopSystem",
    "loop_system",
]
