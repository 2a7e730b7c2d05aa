"""TensorBoard scalars for the JAX agents, in the layout SB3 writes (`RUN/tb/run_1/events.out.tfevents.*`).

Written with TensorBoard's own event writer, so the JAX path does not import PyTorch.
"""

from __future__ import annotations

import time
from pathlib import Path

from tensorboard.compat.proto.event_pb2 import Event
from tensorboard.compat.proto.summary_pb2 import Summary
from tensorboard.summary.writer.event_file_writer import EventFileWriter

#: SB3's `tb_log_name="run"` first folder; a resumed run appends to it, as SB3 does.
RUN_LOG = "run_1"


class ScalarWriter:
    """Scalars by env step into one TensorBoard log folder."""

    def __init__(self, logdir: Path) -> None:
        Path(logdir).mkdir(parents=True, exist_ok=True)
        self._writer = EventFileWriter(str(logdir))

    def add(self, step: int, scalars: dict[str, float]) -> None:
        """Record `scalars` (tag -> value) at `step` env steps."""
        values = [Summary.Value(tag=k, simple_value=float(v)) for k, v in scalars.items()]
        self._writer.add_event(Event(wall_time=time.time(), step=int(step), summary=Summary(value=values)))

    def close(self) -> None:
        """Flush and stop the writer's thread."""
        self._writer.close()
