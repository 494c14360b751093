"""Map the design card's top-level folders onto the single namespace ``rebcosim``.

``models/``, ``master/`` and ``fmus/`` sit at the repository root (docs/design.md §2) but install as
``rebcosim.models``, ``rebcosim.master`` and ``rebcosim.fmus``; the root ``__init__.py`` is the
``rebcosim`` package itself. Nothing else (tests, benchmarks, scenarios) is installed as code.
"""

from setuptools import find_packages, setup

SUBPACKAGES = find_packages(where=".", include=["models", "models.*", "master", "master.*", "fmus", "fmus.*"])

setup(
    packages=["rebcosim"] + [f"rebcosim.{name}" for name in SUBPACKAGES],
    package_dir={"rebcosim": "."},
)
