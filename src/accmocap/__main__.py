"""``python -m accmocap`` is the ``accmocap`` command."""

import sys

from .cli import main

sys.exit(main())
