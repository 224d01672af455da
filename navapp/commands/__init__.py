"""Sub-commands of the ``navapp`` command line (floor 5: may import anything)."""
