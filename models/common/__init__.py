"""Objects shared by the EM and mechanical models: the coupling grid and material constants."""

from .errors import ConvergenceError, ModelError, ModelInputError
from .grid import CouplingGrid, parse_grid
from .materials import SEED_GEOMETRY, SEED_POWER_LAW, SEED_TAPE, PowerLaw, TapeGeometry, TapeMaterial

__all__ = [
    "CouplingGrid",
    "parse_grid",
    "ModelError",
    "ModelInputError",
    "ConvergenceError",
    "TapeGeometry",
    "TapeMaterial",
    "PowerLaw",
    "SEED_GEOMETRY",
    "SEED_TAPE",
    "SEED_POWER_LAW",
]
