"""`python -m klane` is the same as the `klane` console script."""

import sys

from klane.cli import main

if __name__ == "__main__":
    sys.exit(main())
