"""``python -m abs_hil``: the same as the ``abs-hil`` command."""

import sys

from abs_hil.cli import main

if __name__ == "__main__":  # not when a spawned worker process imports it
    sys.exit(main())
