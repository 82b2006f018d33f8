"""``python -m robcompose.cli``: the same entry point as the ``robcompose`` command."""

import sys

from robcompose.cli import main

sys.exit(main())
