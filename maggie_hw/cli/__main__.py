"""``python -m maggie_hw.cli``: the ``maggie`` command."""

import sys

from maggie_hw.cli import main

sys.exit(main())
