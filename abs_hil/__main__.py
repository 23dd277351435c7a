"""``python -m abs_hil``: the same as the ``abs-hil`` command."""

import sys

from abs_hil.cli import main

sys.exit(main())
