"""`python -m jaxfield ...` runs the `jaxfield` command (see `jaxfield.cli`)."""

import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())
