"""Run optistrain.track on a folder into a results file, printing each frame as it is stored.

Used by tests/test_results.py as a real subprocess that is killed with SIGKILL mid-run:
``python tests/track_helper.py FOLDER OUT [--resume] [--delay S]``.
"""

import sys
import time

import optistrain


def main() -> None:
    folder, out = sys.argv[1], sys.argv[2]
    resume = "--resume" in sys.argv
    delay = float(sys.argv[sys.argv.index("--delay") + 1]) if "--delay" in sys.argv else 0.0

    def report(t, field):
        print(f"frame {t}", flush=True)
        time.sleep(delay)

    optistrain.track(folder, update=4, out=out, resume=resume, progress=False, callback=report)
    print("done", flush=True)


if __name__ == "__main__":
    main()
