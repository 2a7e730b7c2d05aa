"""Where a process's wall time goes: sample every thread's Python stack every 5 ms while a script runs.

    python benchmarks/stack_sampler.py record OUT.json train.py agent=ppo_jax ++env.kwargs.device=gpu
    python benchmarks/stack_sampler.py show OUT.json [--bucket 0.25] [--thread main]

`record` runs the script as `__main__` in this process (Hydra and all) and writes the samples:
[seconds from start, thread ("main" or its id), stack as "path:line:function", innermost last].
`show` prints, per thread and time bucket, the most common pair (innermost frame of this project,
innermost frame): a timeline of what each thread did, e.g. the BENCHMARKS.md "Fifteenth session"
breakdown. A thread holding the GIL in a long C call is sampled less often: read the buckets'
sample counts with that in mind.
"""

from __future__ import annotations

import argparse
import collections
import json
import runpy
import sys
import threading
import time
import traceback
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: Frames of this project: paths relative to the repository root start with one of these.
OURS = ("sim/", "crazyflow_envs/", "agents/", "train.py")


def _where(frame: traceback.FrameSummary) -> str:
    """ "path:line:function", the path relative to the repository root (else its last two parts)."""
    path = Path(frame.filename)
    name = path.relative_to(ROOT).as_posix() if path.is_relative_to(ROOT) else "/".join(path.parts[-2:])
    return f"{name}:{frame.lineno}:{frame.name}"


def record(out_path: str, argv: list[str]) -> None:
    """Run `argv` (a script and its arguments) under the sampler; write the samples to `out_path`."""
    t0, samples, main_id, done = time.perf_counter(), [], threading.get_ident(), threading.Event()

    def sample() -> None:
        me = threading.get_ident()
        while not done.is_set():
            t = round(time.perf_counter() - t0, 3)
            for tid, frame in sys._current_frames().items():
                if tid != me:
                    stack = [_where(f) for f in traceback.extract_stack(frame)]
                    samples.append((t, "main" if tid == main_id else str(tid), stack[-40:]))
            done.wait(0.005)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    sys.argv = list(argv)
    try:
        runpy.run_path(argv[0], run_name="__main__")
    except SystemExit:
        pass
    finally:
        done.set()
        sampler.join()
        with open(out_path, "w") as f:
            json.dump(samples, f)
        print(
            f"stack_sampler: {len(samples)} samples in {time.perf_counter() - t0:.2f} s -> {out_path}", file=sys.stderr
        )


def show(path: str, bucket: float, thread: str | None) -> None:
    """Print each thread's timeline: per bucket, its most common (our frame | innermost frame) and the counts."""
    by: dict[str, dict[int, collections.Counter]] = collections.defaultdict(
        lambda: collections.defaultdict(collections.Counter)
    )
    with open(path) as f:
        for t, th, stack in json.load(f):
            ours = [s for s in stack if s.startswith(OURS)]
            by[th][int(t / bucket)][f"{ours[-1] if ours else '-'} | {stack[-1]}"] += 1
    for th in sorted(by, key=lambda x: x != "main"):
        if thread is not None and th != thread:
            continue
        print(f"== thread {th}")
        last = None
        for k in sorted(by[th]):
            top, n = by[th][k].most_common(1)[0]
            if top != last:
                print(f"{k * bucket:7.2f} s  {n}/{sum(by[th][k].values())}  {top}")
            last = top


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="mode", required=True)
    rec = sub.add_parser("record", help="run a script under the sampler")
    rec.add_argument("out")
    rec.add_argument("argv", nargs=argparse.REMAINDER, help="the script and its arguments")
    sh = sub.add_parser("show", help="print the timeline of a recording")
    sh.add_argument("path")
    sh.add_argument("--bucket", type=float, default=0.25, help="seconds per line")
    sh.add_argument("--thread", default=None, help='only this thread ("main" or an id)')
    args = parser.parse_args()
    if args.mode == "record":
        if not args.argv:
            parser.error("record needs a script to run")
        record(args.out, args.argv)
    else:
        show(args.path, args.bucket, args.thread)


if __name__ == "__main__":
    main()
