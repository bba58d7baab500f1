"""``python -m curator_gui [PROJECT]``: the same as the ``curator-gui`` command."""

import sys

from .app import main

sys.exit(main())
