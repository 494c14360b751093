"""Test tools of the master: other FMI hosts as plain functions (:mod:`.hosts`), a call in a fresh interpreter
(:mod:`.isolated`) and the process-size growth of FMU-state patterns (:mod:`.leaks`).

The units the tests and the shipped oscillator scenario run are in :mod:`rebcosim.master.oscillator_units`.
"""
