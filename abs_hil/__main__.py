"""``python -m abs_hil``: the same as the ``abs-hil`` command."""

from abs_hil.cli import entry

if __name__ == "__main__":  # not when a spawned worker process imports it
    entry()
