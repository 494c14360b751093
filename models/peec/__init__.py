"""Electromagnetics: PEEC loop-current model of the REBCO sheet (DESIGN.md §5)."""
