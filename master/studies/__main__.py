"""``python -m rebcosim.master.studies``: the same as ``rebcosim study``."""

import sys

from .cli import main

if __name__ == "__main__":  # not when imported (the doctest collection walks every module)
    sys.exit(main())
