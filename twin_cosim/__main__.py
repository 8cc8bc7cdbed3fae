"""``python -m twin_cosim ...`` is ``twin-cosim ...``."""

import sys

from twin_cosim.cli import main

sys.exit(main())
