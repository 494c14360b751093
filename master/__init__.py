"""Generic fmpy-based FMI 2.0 co-simulation master: units, schemes, step control, results, CLI."""
