"""Ctrl-C and SIGTERM during training: a flag checked at safe points instead of an exception anywhere.

Python's default SIGINT handler raises KeyboardInterrupt at whatever bytecode runs next: inside
SB3's rollout, in a tqdm finaliser, or while XLA compiles on other threads, which ended runs in a
40-line traceback or a segmentation fault. `install()` (first thing in train.py) replaces it with a
handler that only records the signal; the training loops call `check(steps)` between steps, after
writing a checkpoint, and train.py turns the `Interrupted` it raises into one line (`report`) and
exit status 128 + the signal number.

Python runs a signal handler only between bytecodes, so a signal that arrives while XLA compiles
for tens of seconds would wait for the compile. The C-level handler also writes the signal to a
wake-up pipe that a watcher thread reads: if the main thread has not reached a safe point
`GRACE_S` seconds later and no training step has run since the last checkpoint (`abortable`),
nothing can be lost, and the watcher reports and ends the process at once.
"""

from __future__ import annotations

import os
import signal
import sys
import threading

#: Seconds the watcher gives the main thread to reach a safe point before ending an abortable run.
GRACE_S = 2.0

_received: int | None = None  # the first signal received
_abortable = True  # nothing unsaved: no training step since the last checkpoint
_steps = 0  # env steps saved (what an abort reports)
_run_dir: str | None = None
_handled = False  # the main thread reached a safe point and is ending the run itself
_reported = threading.Lock()
_done = False
#: Whether a progress bar is drawing on stderr (the watcher then starts its line on a fresh one).
bar_open = False


class Interrupted(Exception):  # noqa: N818 - not an error: the run stopped on request
    """Training stopped at a safe point after SIGINT/SIGTERM; `steps` env steps are saved."""

    def __init__(self, steps: int, signum: int) -> None:
        super().__init__(f"interrupted at {steps} steps")
        self.steps, self.signum = int(steps), signum

    @property
    def exit_code(self) -> int:
        """128 + the signal number, as a shell reports a process ended by it (130 for Ctrl-C)."""
        return 128 + self.signum


def _record(signum: int, _frame: object = None) -> None:
    global _received
    if _received is None:  # a second Ctrl-C while the checkpoint is written changes nothing
        _received = signum


def _watch(fd: int) -> None:
    while True:
        try:
            data = os.read(fd, 16)
        except OSError:
            return
        if not data:
            return
        _record(data[0])
        threading.Event().wait(GRACE_S)
        if _abortable and not _handled:
            report(_steps)
            os._exit(128 + _received)


def install() -> None:
    """Record SIGINT and SIGTERM instead of raising, and start the watcher; call once, from the main thread."""
    signal.signal(signal.SIGINT, _record)
    signal.signal(signal.SIGTERM, _record)
    r, w = os.pipe()
    os.set_blocking(w, False)
    signal.set_wakeup_fd(w, warn_on_full_buffer=False)
    threading.Thread(target=_watch, args=(r,), name="interrupt-watcher", daemon=True).start()


def requested() -> int | None:
    """The signal received, if any."""
    return _received


def set_run(run_dir: object, steps: int = 0) -> None:
    """The run folder the message names, and the env steps already saved in it."""
    global _run_dir, _steps
    _run_dir, _steps = str(run_dir), int(steps)


def progress(unsaved: bool, steps: int | None = None) -> None:
    """Tell the watcher whether training has run steps that only a checkpoint at a safe point would keep."""
    global _abortable, _steps
    _abortable = not unsaved
    if steps is not None:
        _steps = int(steps)


def check(steps: int) -> None:
    """At a safe point: raise `Interrupted` if a signal came (the caller has saved `steps` steps)."""
    global _handled
    if _received is not None:
        _handled = True
        raise Interrupted(steps, _received)


def report(steps: int) -> None:
    """Print the one line of an interrupted run, once (the watcher and the main thread may both try)."""
    global _done
    with _reported:
        if _done:
            return
        _done = True
        if bar_open:
            print(file=sys.stderr)
        if _run_dir is None:
            print("interrupted before the run started; nothing was saved", file=sys.stderr, flush=True)
        else:
            print(f"interrupted at {steps} steps; resume with: python train.py resume={_run_dir}",
                  file=sys.stderr, flush=True)  # fmt: skip
