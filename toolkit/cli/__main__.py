"""``python -m visemecap.toolkit.cli``: the ``toolkit`` command."""

import sys

from visemecap.toolkit.cli import main

sys.exit(main())
