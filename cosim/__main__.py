"""python -m cosim: same as the scara-cosim command."""

import sys

from .cli import program

sys.exit(program())
