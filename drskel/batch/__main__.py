import sys

from drskel.cli.batch import main

if __name__ == "__main__":  # a spawned Dask worker imports this module again: it must not run the batch
    sys.exit(main())
