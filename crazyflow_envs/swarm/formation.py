"""Formation slots: grid, circle and line layouts, drawn per episode and assigned to the drones."""

from __future__ import annotations

import enum

import jax
import jax.numpy as jnp
import numpy as np


class Formation(enum.StrEnum):
    """Formation shapes; `random` draws one of the others per episode and world."""

    grid = "grid"
    circle = "circle"
    line = "line"
    random = "random"


#: Shapes in the order of their integer ids inside the jitted code (`random` is -1).
SHAPES = (Formation.grid, Formation.circle, Formation.line)


def shape_id(formation: Formation | str) -> int:
    """Integer id of a formation name: its index in `SHAPES`, or -1 for `random`."""
    try:
        f = Formation(formation)
    except ValueError:
        raise ValueError(
            f"formation={formation!r} is unknown; expected one of {[f.value for f in Formation]}"
        ) from None
    return -1 if f == Formation.random else SHAPES.index(f)


def unit_layouts(n_drones: int) -> np.ndarray:
    """(3, D, 2) slot offsets of each shape in `SHAPES` for a spacing of 1 m, centred on the origin.

    Neighbouring slots are exactly 1 m apart: grid rows and columns, circle chords, line steps.
    """
    i = np.arange(n_drones)
    side = int(np.ceil(np.sqrt(n_drones)))
    rows = int(np.ceil(n_drones / side))
    grid = np.stack([i % side - (side - 1) / 2, i // side - (rows - 1) / 2], -1)
    radius = 0.5 / np.sin(np.pi / n_drones) if n_drones > 1 else 0.0
    angle = 2 * np.pi * i / n_drones
    circle = radius * np.stack([np.cos(angle), np.sin(angle)], -1)
    line = np.stack([i - (n_drones - 1) / 2, np.zeros(n_drones)], -1)
    return np.stack([grid, circle, line]).astype(np.float64)


def draw_slots(
    key: jax.Array, n_worlds: int, n_drones: int, shape_option: jax.Array, spacing_range: jax.Array,
    center_half: float, height_range: tuple[float, float], dtype: jnp.dtype,
) -> tuple[jax.Array, jax.Array, jax.Array]:  # fmt: skip
    """Draw one formation per world: shape (option, or uniform when -1), spacing, yaw and centre.

    Returns:
        slots (W, D, 3) world frame [m] in layout order, shape ids (W,) int32, spacing (W,) [m].

    """
    k_shape, k_space, k_yaw, k_xy, k_z = jax.random.split(key, 5)
    drawn = jax.random.randint(k_shape, (n_worlds,), 0, len(SHAPES))
    shape = jnp.where(shape_option < 0, drawn, shape_option).astype(jnp.int32)
    spacing = jax.random.uniform(k_space, (n_worlds,), dtype, spacing_range[0], spacing_range[1])
    layout = jnp.asarray(unit_layouts(n_drones), dtype)[shape] * spacing[:, None, None]  # (W, D, 2)
    yaw = jax.random.uniform(k_yaw, (n_worlds,), dtype, -jnp.pi, jnp.pi)
    c, s = jnp.cos(yaw)[:, None], jnp.sin(yaw)[:, None]
    xy = jnp.stack([c * layout[..., 0] - s * layout[..., 1], s * layout[..., 0] + c * layout[..., 1]], -1)
    center_xy = jax.random.uniform(k_xy, (n_worlds, 1, 2), dtype, -center_half, center_half)
    z = jax.random.uniform(k_z, (n_worlds, 1, 1), dtype, height_range[0], height_range[1])
    slots = jnp.concatenate([xy + center_xy, jnp.broadcast_to(z, (n_worlds, n_drones, 1))], -1)
    return slots, shape, spacing


def assign_slots(start: jax.Array, slots: jax.Array, sweeps: int = 4) -> jax.Array:
    """Give each drone a slot: greedy nearest slots, then pairwise swaps that shorten the squared paths.

    The greedy pass (drone 0 takes its nearest slot, drone 1 the nearest left, ...) leaves the last
    drones long paths that cross the others'. The swap passes then visit every drone in turn and
    swap its slot with the partner whose swap lowers the sum of squared start-to-slot distances
    most. Where no swap improves, drones flying straight to their slots and arriving together keep
    every pair at least 1/sqrt(2) of the smaller of its start and slot separations apart (the
    pairwise argument of Turpin et al., "CAPT: Concurrent assignment and planning of trajectories
    for multiple robots", IJRR 2014); greedy alone sends some pairs straight through each other.

    Args:
        start: (W, D, 3) drone positions [m].
        slots: (W, D, 3) slot positions [m].
        sweeps: passes over all drones; each pass is D steps of O(W D) work. Four reach a
            swap-free assignment in nearly every world of up to a few dozen drones.

    Returns:
        (W, D, 3) the slot of each drone.
    """
    n = start.shape[1]
    cost = jnp.linalg.norm(start[:, :, None, :] - slots[:, None, :, :], axis=-1)  # (W, drone, slot)

    def take(i: int, carry: tuple[jax.Array, jax.Array]) -> tuple[jax.Array, jax.Array]:
        taken, choice = carry
        j = jnp.argmin(jnp.where(taken, jnp.inf, cost[:, i]), axis=-1)
        return taken | jax.nn.one_hot(j, n, dtype=bool), choice.at[:, i].set(j)

    init = (jnp.zeros(cost.shape[::2], bool), jnp.zeros(cost.shape[:2], jnp.int32))
    _, choice = jax.lax.fori_loop(0, n, take, init)
    assigned = jnp.take_along_axis(slots, choice[..., None], axis=1)
    return jax.lax.fori_loop(0, sweeps * n, lambda k, a: _best_swap(start, a, k % n), assigned)


def _best_swap(start: jax.Array, assigned: jax.Array, i: jax.Array) -> jax.Array:
    """Swap drone i's slot with the partner that lowers the summed squared distances most, if any does."""
    sq = lambda a, b: jnp.sum((a - b) ** 2, axis=-1)  # noqa: E731
    start_i = jax.lax.dynamic_index_in_dim(start, i, axis=1)  # (W, 1, 3)
    slot_i = jax.lax.dynamic_index_in_dim(assigned, i, axis=1)
    gain = sq(start_i, slot_i) + sq(start, assigned) - sq(start_i, assigned) - sq(start, slot_i)  # (W, D)
    j = jnp.argmax(gain, axis=-1)
    # A relative threshold: swaps that gain only rounding error would cycle.
    do = jnp.take_along_axis(gain, j[:, None], axis=1)[:, 0] > 1e-9 * (1.0 + jnp.sum(sq(start, assigned), -1))
    slot_j = jnp.take_along_axis(assigned, j[:, None, None], axis=1)  # (W, 1, 3)
    drones = jnp.arange(assigned.shape[1])
    new = jnp.where((drones == i)[None, :, None], slot_j, assigned)
    new = jnp.where((drones[None, :] == j[:, None])[..., None], slot_i, new)
    return jnp.where(do[:, None, None], new, assigned)
