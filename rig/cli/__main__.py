"""``python -m visemecap.rig.cli``: the ``rig`` command."""

import sys

from visemecap.rig.cli import main

sys.exit(main())
