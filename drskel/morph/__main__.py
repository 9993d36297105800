"""``python -m drskel.morph``: see :mod:`drskel.cli.morph`."""

import sys

from drskel.cli.morph import main

sys.exit(main())
