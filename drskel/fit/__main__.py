import sys

from drskel.cli.fit import main

sys.exit(main())
