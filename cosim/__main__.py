"""python -m cosim: same as the scara-cosim command."""

import sys

from .cli import main

sys.exit(main())
