"""A real process for the crash-safety tests (tests/test_crash.py): tracks a folder of frames into a
results file, printing "start" before tracking and "frame t" once frame t is stored.

``python tests/crash_helper.py FOLDER OUT [--resume] [--delay S] [--fsize BYTES] [--iterate]``

--delay    seconds to sleep after each frame (stretches the run so that kills land inside it)
--fsize    a file-size limit (RLIMIT_FSIZE, SIGXFSZ ignored): writes past it fail with EFBIG
--iterate  give the frames as an iterator (unknown length: the file grows in blocks)
Options of the run: block 16, step 4, search 3, update every 3 frames.
"""

import glob
import os
import resource
import signal
import sys
import time

import cv2

import optistrain

OPTIONS = dict(block=16, step=4, search=3, update=3, refine=None)   # the CSM layout: the size limits below are set for it


def main() -> int:
    folder, out = sys.argv[1], sys.argv[2]
    resume = "--resume" in sys.argv
    delay = float(sys.argv[sys.argv.index("--delay") + 1]) if "--delay" in sys.argv else 0.0
    if "--fsize" in sys.argv:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        limit = int(sys.argv[sys.argv.index("--fsize") + 1])
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, resource.RLIM_INFINITY))
    frames = folder
    if "--iterate" in sys.argv:
        frames = (cv2.imread(f, cv2.IMREAD_UNCHANGED) for f in sorted(glob.glob(os.path.join(folder, "*.png"))))

    def report(t, field):
        print(f"frame {t}", flush=True)
        time.sleep(delay)

    print("start", flush=True)
    try:
        optistrain.track(frames, out=out, resume=resume, progress=False, callback=report, **OPTIONS)
    except OSError as exc:
        print(f"error: {exc}", flush=True)
        return 3
    print("done", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
