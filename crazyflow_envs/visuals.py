"""What a task shows in a recording: named points, arrows, disks and paths, computed from its state.

A task declares its visuals with two hooks (`crazyflow_envs.tasks.task.Task`): `visuals(sim,
task_state, steps)`, a pure function that returns `{name: visual}` with a leading world axis,
evaluated at every logged step inside the recorder's one jitted gather; and `static_visuals()`,
drawn once per recorded world (arrays without the world axis). The recorder
(`crazyflow_envs.recorder`) draws each one under the entity `world_<w>/<name>` (arrows:
`world_<w>/<name>/drone_<d>`), and draws nothing a task does not declare. The types hold arrays
only (static fields are drawing settings), so they pass through `jax.jit` as pytrees; this module
does not import rerun.
"""

from __future__ import annotations

from typing import Any

import jax

from sim.structs import pytree_dataclass, static_field

Color = tuple[int, int, int] | None  # RGB 0-255; None: rerun's default colour for the entity


@pytree_dataclass
class Points:
    """Points (Points3D): `pos` (W, k, 3) world frame [m], e.g. a goal (k = 1) or formation slots (k = D)."""

    pos: jax.Array
    color: Color = static_field(default=None)


@pytree_dataclass
class Arrows:
    """An arrow from each drone (Arrows3D): `vector` (W, D, 3) world frame, e.g. a commanded velocity [m/s]."""

    vector: jax.Array
    color: Color = static_field(default=None)


@pytree_dataclass
class Disk:
    """A flat disk (Ellipsoids3D, 2 mm thick): `center` (W, 3) world frame [m], `radius` [m], e.g. a landing pad."""

    center: jax.Array
    radius: float = static_field(default=0.1)
    color: Color = static_field(default=(40, 160, 40))


@pytree_dataclass
class Polyline:
    """A polyline (LineStrips3D): `points` (W, k, 3) world frame [m], e.g. a reference lap or a gate's frame."""

    points: jax.Array
    color: Color = static_field(default=(120, 120, 120))


Visual = Points | Arrows | Disk | Polyline
VISUAL_TYPES = (Points, Arrows, Disk, Polyline)


#: Names the recorder itself draws under `world_<w>/`; a visual may not take them.
RESERVED = ("trail", "action", "reward", "reward_terms", "is_success", "episode", "events", "bounds")


def check_visuals(visuals: Any, where: str) -> dict[str, Visual]:  # noqa: ANN401
    """`visuals` after checking it maps entity names to `Visual`s; raises TypeError naming `where`."""
    if not isinstance(visuals, dict):
        kind = type(visuals).__name__
        raise TypeError(f"{where} must return a dict of name -> Points/Arrows/Disk/Polyline, got {kind}")
    for name, v in visuals.items():
        if not isinstance(name, str) or not name or name in RESERVED or name.startswith("drone_"):
            raise TypeError(
                f"{where}: visual names must be non-empty strings other than {RESERVED} and drone_<d>, got {name!r}"
            )
        if not isinstance(v, VISUAL_TYPES):
            kind = type(v).__name__
            raise TypeError(f"{where}: visual {name!r} must be a Points, Arrows, Disk or Polyline, got {kind}")
    return visuals
