"""Names the window and the command line share, Qt- and numpy-free (argparse reads them at start-up).

``COLOUR_MODE_NAMES`` are the names of ``app.colour_modes.COLOUR_MODES``, kept here
so that ``--colour`` needs no numpy; a test keeps the two equal.
"""

MODES = ("training", "monitor", "review")
CAMERAS = ("top", "side", "iso")
COLOUR_MODE_NAMES = ("class", "modulus")
