"""``python -m cobt.cli``: the ``cobt`` command."""

import sys

from . import main

sys.exit(main())
