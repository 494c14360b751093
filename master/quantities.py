"""Physical quantities at the scenario boundary: ``"10 mm"`` → 0.01 (SI), converted once, on load.

Everything inside rebcosim is SI. A scenario file may write a value either as a plain number, which is
taken to be SI already, or as a string ``"<number> <unit>"`` with one of the units in :data:`UNITS`;
:func:`to_si` converts it and checks that the unit measures the quantity the key expects (a length key
rejects ``"5 T"``). Nothing past the scenario loader ever sees a non-SI number.

>>> to_si("45 mm", "m")
0.045
>>> round(to_si("18 deg", "rad"), 6)
0.314159
>>> round(to_si("1 T/min", "T/s"), 6)
0.016667
>>> to_si(2.5, "s")
2.5
>>> to_si("5 T", "m")
Traceback (most recent call last):
...
ValueError: '5 T' is in T (a magnetic flux density), expected a length [m]
"""

from __future__ import annotations

import math
import re

#: unit spelling → (multiplier, divisor, SI unit): value_SI = number · multiplier / divisor. Exact definitions
#: (SI brochure, 9th ed.); sub-unit prefixes are divisors so that "50 um" gives the double nearest 5e-5.
_DEFINITIONS: dict[str, tuple[float, float, str]] = {
    # length
    "m": (1.0, 1.0, "m"),
    "cm": (1.0, 1e2, "m"),
    "mm": (1.0, 1e3, "m"),
    "um": (1.0, 1e6, "m"),
    "µm": (1.0, 1e6, "m"),
    "km": (1e3, 1.0, "m"),
    # time
    "s": (1.0, 1.0, "s"),
    "ms": (1.0, 1e3, "s"),
    "us": (1.0, 1e6, "s"),
    "min": (60.0, 1.0, "s"),
    "h": (3600.0, 1.0, "s"),
    # angle
    "rad": (1.0, 1.0, "rad"),
    "mrad": (1.0, 1e3, "rad"),
    "deg": (math.pi, 180.0, "rad"),
    # magnetic flux density and its rate
    "T": (1.0, 1.0, "T"),
    "mT": (1.0, 1e3, "T"),
    "T/s": (1.0, 1.0, "T/s"),
    "mT/s": (1.0, 1e3, "T/s"),
    "T/min": (1.0, 60.0, "T/s"),
    # current, force, stress, mass, frequency, temperature
    "A": (1.0, 1.0, "A"),
    "mA": (1.0, 1e3, "A"),
    "kA": (1e3, 1.0, "A"),
    "N": (1.0, 1.0, "N"),
    "mN": (1.0, 1e3, "N"),
    "kN": (1e3, 1.0, "N"),
    "Pa": (1.0, 1.0, "Pa"),
    "kPa": (1e3, 1.0, "Pa"),
    "MPa": (1e6, 1.0, "Pa"),
    "GPa": (1e9, 1.0, "Pa"),
    "kg": (1.0, 1.0, "kg"),
    "g": (1.0, 1e3, "kg"),
    "Hz": (1.0, 1.0, "Hz"),
    "kHz": (1e3, 1.0, "Hz"),
    "K": (1.0, 1.0, "K"),
}

#: unit spelling → (factor to SI, SI unit)
UNITS: dict[str, tuple[float, str]] = {name: (m / d, si) for name, (m, d, si) in _DEFINITIONS.items()}


def convert(number: float, unit: str) -> float:
    """``number`` in ``unit`` → SI (multiply by the multiplier, then divide by the divisor: exact prefixes).

    >>> convert(45.0, "mm"), convert(50.0, "um")
    (0.045, 5e-05)
    """
    multiplier, divisor, _ = _DEFINITIONS[unit]
    return number * multiplier / divisor


def from_si(value: float, unit: str) -> float:
    """An SI value expressed in ``unit`` (the inverse of :func:`convert`), for FMUs that declare a non-SI unit.

    >>> from_si(0.045, "mm")
    45.0
    """
    multiplier, divisor, _ = _DEFINITIONS[unit]
    return value * divisor / multiplier


#: SI unit → what it measures, for error messages.
QUANTITY_NAMES: dict[str, str] = {
    "m": "a length",
    "s": "a time",
    "rad": "an angle",
    "T": "a magnetic flux density",
    "T/s": "a field rate",
    "A": "a current",
    "N": "a force",
    "Pa": "a stress",
    "kg": "a mass",
    "Hz": "a frequency",
    "K": "a temperature",
}

#: SI unit → its exponents of the FMI 2.0 base units (kg, m, s, A, K, mol, cd, rad), as a UnitDefinitions
#: BaseUnit states them (FMI 2.0 §2.2.2)
BASE_EXPONENTS: dict[str, tuple[int, ...]] = {
    "m": (0, 1, 0, 0, 0, 0, 0, 0),
    "s": (0, 0, 1, 0, 0, 0, 0, 0),
    "rad": (0, 0, 0, 0, 0, 0, 0, 1),
    "T": (1, 0, -2, -1, 0, 0, 0, 0),
    "T/s": (1, 0, -3, -1, 0, 0, 0, 0),
    "A": (0, 0, 0, 1, 0, 0, 0, 0),
    "N": (1, 1, -2, 0, 0, 0, 0, 0),
    "Pa": (1, -1, -2, 0, 0, 0, 0, 0),
    "kg": (1, 0, 0, 0, 0, 0, 0, 0),
    "Hz": (0, 0, -1, 0, 0, 0, 0, 0),
    "K": (0, 0, 0, 0, 1, 0, 0, 0),
}
BASE_UNITS = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")


def base_exponents(base_unit) -> tuple[int, ...]:
    """The exponents of an FMI 2.0 BaseUnit (fmpy's ``Unit.baseUnit``), in the order of :data:`BASE_UNITS`."""
    return tuple(int(getattr(base_unit, name, 0) or 0) for name in BASE_UNITS)


def describe_exponents(exponents: tuple[int, ...]) -> str:
    """``kg·m·s^-2``-style text of base-unit exponents ('1' when all are zero).

    >>> describe_exponents((0, 1, -2, 0, 0, 0, 0, 0))
    'm·s^-2'
    """
    parts = [name if e == 1 else f"{name}^{e}" for name, e in zip(BASE_UNITS, exponents, strict=True) if e]
    return "·".join(parts) or "1"


_QUANTITY = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*([^\s\d].*?)\s*$")


def parse_quantity(text: str) -> tuple[float, str]:
    """Split ``"<number> <unit>"`` into the SI value and its SI unit.

    Raises ``ValueError`` naming the text when it is not a number followed by a unit of :data:`UNITS`.

    >>> parse_quantity("50 um")
    (5e-05, 'm')
    """
    match = _QUANTITY.match(text)
    if match is None:
        raise ValueError(f"{text!r} is not '<number> <unit>' (e.g. '45 mm', '1 T/min', '18 deg')")
    number, unit = match.groups()
    if unit not in UNITS:
        raise ValueError(f"{text!r}: unknown unit {unit!r}; known units: {', '.join(UNITS)}")
    return convert(float(number), unit), UNITS[unit][1]


def describe(si_unit: str) -> str:
    """``"a length [m]"``: the quantity an SI unit measures, for messages."""
    return f"{QUANTITY_NAMES.get(si_unit, 'a quantity')} [{si_unit}]"


def to_si(value: float | int | str, si_unit: str) -> float:
    """Convert a scenario value to SI: a number passes through, ``"<number> <unit>"`` is converted.

    Parameters
    ----------
    value : float | int | str — a plain number (already in ``si_unit``) or ``"<number> <unit>"``
    si_unit : str — the SI unit the key expects (a value of :data:`UNITS`), e.g. ``"m"``

    Raises ``ValueError`` when the string is malformed or measures another quantity.
    """
    if isinstance(value, bool):
        raise ValueError(f"{value!r} is a boolean, expected {describe(si_unit)}")
    if isinstance(value, (int, float)):
        return float(value)
    if not isinstance(value, str):
        raise ValueError(f"{value!r} is not a number or '<number> <unit>', expected {describe(si_unit)}")
    try:
        number, unit = parse_quantity(value)
    except ValueError as exc:
        raise ValueError(f"{exc}; expected {describe(si_unit)}") from None
    if unit != si_unit:
        raise ValueError(f"{value!r} is in {unit} ({QUANTITY_NAMES.get(unit, unit)}), expected {describe(si_unit)}")
    return number
