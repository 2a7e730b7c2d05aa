"""Analytic contact checks of the drones' collision spheres with the floor and with each other.

These mirror MuJoCo's sphere contacts (signed distance < 0) without leaving JAX, so they can run
inside a jitted step; scene obstacles go through MJX (`sim.scene`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from sim.rotation import matvec, quat_to_matrix


def sphere_centers(pos: jax.Array, quat: jax.Array, center_body: jax.Array) -> jax.Array:
    """World positions (W, D, 3) of each drone's collision-sphere center."""
    return pos + matvec(quat_to_matrix(quat), jnp.broadcast_to(center_body, pos.shape))


def floor_contact(centers: jax.Array, radius: float, floor_z: float = 0.0) -> jax.Array:
    """(W, D) bool: the collision sphere reaches below the floor plane."""
    return centers[..., 2] - radius < floor_z


def pair_distances(points: jax.Array) -> jax.Array:
    """(W, D, D) distances between all pairs of points (W, D, 3); the diagonal is +inf.

    Cost and memory grow as D^2: fine for a few hundred drones per world; beyond that a spatial
    grid or neighbour list would be needed.
    """
    diff = points[..., :, None, :] - points[..., None, :, :]
    dist = jnp.sqrt(jnp.sum(diff * diff, axis=-1) + 1e-12)
    eye = jnp.eye(points.shape[-2], dtype=bool)
    return jnp.where(eye, jnp.inf, dist)


def drone_contact(centers: jax.Array, radius: float) -> jax.Array:
    """(W, D) bool: the drone's collision sphere overlaps another drone's."""
    return jnp.any(pair_distances(centers) < 2 * radius, axis=-1)
