"""`python -m ugna …`: the same CLI as the `ugna` console script."""
import sys

from ugna.cli import main

if __name__ == "__main__":
    sys.exit(main())
