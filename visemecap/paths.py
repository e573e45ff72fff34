"""Where the project's shipped data lives (the ``visemecap.configs`` data package)."""

from pathlib import Path

import visemecap.configs

CONFIGS = Path(visemecap.configs.__file__).resolve().parent
