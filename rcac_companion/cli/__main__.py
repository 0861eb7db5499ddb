"""``python -m rcac_companion.cli``: the same as the ``rcac-companion`` command."""

import sys

from rcac_companion.cli import main

sys.exit(main())
