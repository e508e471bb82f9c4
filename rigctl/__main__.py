"""``python -m rigctl``: the ``rigctl`` command."""

import sys

from rigctl.cli import main

sys.exit(main())
