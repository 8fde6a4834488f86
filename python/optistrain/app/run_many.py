"""Many runs at once on a Dask cluster (``optistrain run A.toml B.toml ... --scheduler``): each run
configuration is one task, which tracks its sequence on a worker (one OpenMP thread) into its own
results file, exactly as :func:`optistrain.app.run.run` does on this machine.

The workers read the frames and write the results files themselves, so the paths in the
configurations must mean the same on every machine (shared storage). A run that fails is
reported with its error while the others go on. A worker that dies has its run started again by
Dask on another worker, which resumes the results file the dead one left (resume gives the same
results as an uninterrupted run).
"""

from __future__ import annotations

import os
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

from ..io.frames import read_frames
from .run import check_out, run
from .run_config import ConfigError, read_config, resolve

__all__ = ["RunOutcome", "run_many", "run_task"]

# Retries of a run that raised (e.g. a transient error of shared storage); each resumes the
# results file, so a deterministic error fails again at once.
RETRIES = 1


@dataclass
class RunOutcome:
    """What became of one run.

    Attributes
    ----------
    name : str
        The configuration file, or ``config K`` for the K-th configuration given as a dict.
    out : str or None
        Its results file (None when the configuration itself is invalid).
    error : str or None
        Why it failed (None: it succeeded).
    frames : int or None
        Frames in the results file.
    seconds : float or None
        Time the run took on its worker.
    """

    name: str
    out: str | None
    error: str | None = None
    frames: int | None = None
    seconds: float | None = None

    @property
    def ok(self) -> bool:
        return self.error is None


def run_task(cfg: dict, index: int, topic: str | None) -> dict:
    """One run on a worker (the task of :func:`run_many`): resumes whatever results file a previous
    attempt of this task left (the client made sure none existed before, unless resuming)."""
    clock = time.perf_counter()
    report = None
    if topic is not None:
        from distributed import get_worker  # runs on a worker: the package is there

        worker = get_worker()

        def report(t, field):
            worker.log_event(topic, {"run": index, "frame": int(t)})

    track = run(cfg, resume=True, progress=False, threads=1, callback=report)
    return {"frames": len(track), "seconds": time.perf_counter() - clock}


def run_many(configs, client, *, resume: bool = False, overwrite: bool = False, progress: bool = True,
             names: list[str] | None = None) -> list[RunOutcome]:
    """Run several configurations on a Dask cluster, one task each.

    Parameters
    ----------
    configs : sequence of str, Path or dict
        TOML configuration files (or results files to repeat), or configuration dicts (resolved
        against the working folder).
    client : distributed.Client
    resume : bool
        Continue each run stored in its results file.
    overwrite : bool
        Replace existing results files (they are removed before the runs start).
    progress : bool
        A progress bar per run (frames), and a line per finished run.
    names : list of str, optional
        What to call the runs in messages (default: the file, or ``config K``).

    Returns
    -------
    list of RunOutcome
        In the order of `configs`. A run fails without stopping the others: an invalid
        configuration, two configurations writing the same results file, an existing results
        file without `resume` or `overwrite`, or any error of the run itself.
    """
    from distributed import as_completed  # optional dependency: only with a client

    if resume and overwrite:
        raise ValueError("resume and overwrite exclude each other")
    outcomes, todo, writers = [], [], {}
    for k, item in enumerate(configs):
        name = names[k] if names is not None else (os.fspath(item) if isinstance(item, (str, os.PathLike))
                                                    else f"config {k}")
        try:
            cfg = read_config(item) if isinstance(item, (str, os.PathLike)) else resolve(dict(item))
            out = Path(cfg["out"])
            if str(out) in writers:
                raise ConfigError(f"out: {out} is also the results file of {writers[str(out)]}")
            writers[str(out)] = name
            check_out(out, resume, overwrite)
        except (ValueError, OSError) as exc:
            outcomes.append(RunOutcome(name, None, error=str(exc)))
            continue
        outcomes.append(RunOutcome(name, str(out)))
        todo.append((k, cfg))
    if progress:
        for outcome in outcomes:
            if not outcome.ok:
                print(f"{outcome.name}: failed: {outcome.error}", flush=True)
    if overwrite:
        for _, cfg in todo:
            Path(cfg["out"]).unlink(missing_ok=True)

    bars, topic = {}, None
    if progress and todo:
        from tqdm.auto import tqdm

        topic = f"optistrain-progress-{uuid.uuid4().hex}"
        for position, (k, cfg) in enumerate(todo):
            bars[k] = tqdm(total=_length(cfg), unit="frame", desc=outcomes[k].name, position=position, leave=True)

        def on_event(event):
            _, message = event
            bar = bars.get(message["run"])
            if bar is not None:
                bar.update(message["frame"] + 1 - bar.n)

        client.subscribe_topic(topic, on_event)
    futures = {client.submit(run_task, cfg, k, topic, pure=False, retries=RETRIES,
                             key=f"optistrain-run-{k}-{uuid.uuid4().hex[:8]}"): k for k, cfg in todo}
    try:
        for future in as_completed(futures):
            k = futures[future]
            outcome = outcomes[k]
            try:
                summary = future.result()
                outcome.frames, outcome.seconds = summary["frames"], summary["seconds"]
            except Exception as exc:  # noqa: BLE001 - whatever ended one run is reported; the others go on
                outcome.error = _message(exc)
            if progress:
                bars[k].close()
                bars[k].write(f"{outcome.name}: " + (f"{outcome.frames} frames in {outcome.seconds:.1f} s -> "
                                                      f"{outcome.out}" if outcome.ok else f"failed: {outcome.error}"))
    finally:
        if topic is not None:
            client.unsubscribe_topic(topic)
        for bar in bars.values():
            bar.close()
    return outcomes


def _length(cfg: dict) -> int | None:
    """Frames of a run's sequence, for its progress bar (None when they cannot be listed here)."""
    try:
        return read_frames(cfg["images"], cfg["pattern"]).length()
    except (OSError, ValueError):
        return None


def _message(exc: BaseException) -> str:
    text = str(exc)
    return text if isinstance(exc, (ValueError, OSError)) else f"{type(exc).__name__}: {text}"
