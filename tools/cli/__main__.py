"""``python -m tools.cli``: the same as ``hil``."""

import sys

from tools.cli import main

sys.exit(main())
