"""``python -m twoview.report DIR``: see :mod:`twoview.report`."""

import sys

from twoview.report import main

sys.exit(main())
