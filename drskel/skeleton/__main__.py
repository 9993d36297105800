import sys

from drskel.cli.skeleton import main

sys.exit(main())
