"""``python -m curator_gui [PROJECT]``: the same as the ``curator-gui`` command."""

import sys

from curator_gui.app import main

sys.exit(main())
