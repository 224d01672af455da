"""``python -m navapp`` is the ``navapp`` command."""

from navapp.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
