"""Run optistrain.track on a folder into a results file, printing each frame as it is stored.

Used by tests/test_results.py and tests/test_cluster.py as a real subprocess that is killed with
SIGKILL mid-run: ``python tests/track_helper.py FOLDER OUT [--resume] [--delay S] [--scheduler ADDRESS]``
(with a scheduler, each frame's points are matched on that Dask cluster).
"""

import sys
import time

import optistrain


def main() -> None:
    folder, out = sys.argv[1], sys.argv[2]
    resume = "--resume" in sys.argv
    delay = float(sys.argv[sys.argv.index("--delay") + 1]) if "--delay" in sys.argv else 0.0
    client = None
    if "--scheduler" in sys.argv:
        from distributed import Client

        client = Client(sys.argv[sys.argv.index("--scheduler") + 1])

    def report(t, field):
        print(f"frame {t}", flush=True)
        time.sleep(delay)

    optistrain.track(folder, update=4, out=out, resume=resume, progress=False, callback=report, client=client)
    print("done", flush=True)


if __name__ == "__main__":
    main()
