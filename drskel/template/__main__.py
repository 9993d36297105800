import sys

from drskel.cli.template import main

sys.exit(main())
