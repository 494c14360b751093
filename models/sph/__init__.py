"""SPH mechanics of the tape (DESIGN.md §4)."""
