"""``python -m app``: the app's program (``app.cli``)."""

import sys

from .cli import main

sys.exit(main())
