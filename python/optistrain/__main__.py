import sys

from .app.cli import main

if __name__ == "__main__":  # not when a worker process (spawned by a local Dask cluster) imports it
    sys.exit(main())
