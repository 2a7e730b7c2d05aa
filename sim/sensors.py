"""Depth images by ray casting through MJX: pure JAX, jit-compiled, all worlds at once.

Each pixel casts one ray through its centre with `mujoco.mjx.ray`. The result is depth along the
camera's optical axis [m], the quantity MuJoCo's own depth render returns (not the distance along
the ray); pixels whose ray hits nothing are +inf. Images are (n_worlds, height, width), row 0 at the
top, as `Sim.render` returns them.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import numpy as np

if TYPE_CHECKING:
    from mujoco import mjx

    from sim.sim import Sim

#: MuJoCo's default visible geom groups (0, 1, 2): what `Sim.render` shows.
RENDERED_GROUPS = (1, 1, 1, 0, 0, 0)
#: Rays cast per vectorised chunk; bounds memory at many worlds times many pixels.
_RAYS_PER_CHUNK = 1 << 17


def check_resolution(resolution: object) -> tuple[int, int]:
    """Return (width, height) [px] or raise ValueError naming `resolution`."""
    ok = isinstance(resolution, Sequence) and len(resolution) == 2
    ok = ok and all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v > 0 for v in resolution)
    if not ok:
        raise ValueError(f"resolution must be (width, height) with two positive integers, got {resolution!r}")
    return int(resolution[0]), int(resolution[1])


def camera_id(model: Any, camera: int | str, allow_free: bool = False) -> int:  # noqa: ANN401
    """Id of `camera` (name or id) in a MuJoCo or MJX model; ValueError naming `camera` if unknown."""
    import mujoco

    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) if isinstance(model, mujoco.MjModel)
             else _mjx_name(model, i) for i in range(model.ncam)]  # fmt: skip
    if isinstance(camera, str):
        if camera in names:
            return names.index(camera)
    elif isinstance(camera, (int, np.integer)) and not isinstance(camera, bool):
        if 0 <= camera < model.ncam or (allow_free and camera == -1):
            return int(camera)
    free = " or -1 (free camera)" if allow_free else ""
    raise ValueError(f"camera={camera!r} is unknown; expected one of {names}, an id in [0, {model.ncam}){free}")


def _mjx_name(m: mjx.Model, i: int) -> str:
    start = int(m.name_camadr[i])
    return m.names[start:].split(b"\0", 1)[0].decode()


def camera_rays(fovy_deg: float, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Return unit ray directions (H*W, 3) in the camera frame through the pixel centres, and their cos to the axis.

    MuJoCo cameras look along -z with x to the right and y up; `fovy_deg` is the vertical field of
    view and the horizontal one follows from the aspect ratio, as in MuJoCo's renderer.
    """
    half_h = math.tan(math.radians(fovy_deg) / 2.0)
    half_w = half_h * width / height
    u = ((np.arange(width) + 0.5) / width * 2.0 - 1.0) * half_w
    v = (1.0 - (np.arange(height) + 0.5) / height * 2.0) * half_h
    uu, vv = np.meshgrid(u, v)  # (H, W): row 0 is the top of the image
    dirs = np.stack([uu, vv, -np.ones_like(uu)], axis=-1).reshape(-1, 3)
    norm = np.linalg.norm(dirs, axis=-1, keepdims=True)
    return dirs / norm, 1.0 / norm[:, 0]


def build_render_depth_fn(
    mjx_model: mjx.Model,
    camera: int | str,
    resolution: tuple[int, int],
    geomgroup: Sequence[int] = (),
    bodyexclude: Sequence[int] = (),
) -> Callable[[Sim | mjx.Data], jax.Array]:
    """Build a jitted depth renderer for one camera.

    Args:
        mjx_model: the scene's MJX model (`sim.mjx_model`).
        camera: camera name or id (not -1: the free camera has no pose in the model).
        resolution: (width, height) [px].
        geomgroup: per-group include flags as in `mujoco.mjx.ray` (empty: every group).
        bodyexclude: body ids whose geoms the rays ignore.

    Returns:
        fn(sim_or_data) -> (n_worlds, height, width) depth [m]; accepts a `Sim` (poses are synced
        first) or a batched, posed `mjx.Data` (pure, for use inside jit).

    """
    from mujoco import mjx

    cam = camera_id(mjx_model, camera)
    width, height = check_resolution(resolution)
    dirs, cos = camera_rays(float(mjx_model.cam_fovy[cam]), width, height)
    dirs_cam, cos = jnp.asarray(dirs, jnp.float32), jnp.asarray(cos, jnp.float32)
    group, exclude = tuple(int(g) for g in geomgroup), [int(b) for b in bodyexclude] or -1

    def one_world(d: mjx.Data) -> jax.Array:
        origin, rot = d.cam_xpos[cam], d.cam_xmat[cam]
        dirs_world = dirs_cam @ rot.T
        dist, _ = jax.vmap(lambda v: mjx.ray(mjx_model, d, origin, v, group, True, exclude))(dirs_world)
        return jnp.where(dist < 0, jnp.inf, dist * cos).reshape(height, width)

    @jax.jit
    def render(d: mjx.Data) -> jax.Array:
        batch = max(1, _RAYS_PER_CHUNK // (width * height))
        return jax.lax.map(one_world, d, batch_size=batch)

    def fn(sim_or_data: Sim | mjx.Data) -> jax.Array:
        data = sim_or_data if isinstance(sim_or_data, mjx.Data) else sim_or_data.mjx_data
        return render(data)

    return fn


def render_depth(sim: Sim, camera: int | str, resolution: tuple[int, int], include_drone: bool = True) -> jax.Array:
    """Depth images (n_worlds, height, width) [m] of `camera` in every world, ray-cast through MJX.

    Rays see what `Sim.render` shows (geom groups 0-2: the scene and the drones' visuals). With
    `include_drone=False` they pass through every drone. The compiled renderer is cached per
    camera, resolution and flag until the scene is rebuilt.
    """
    cam = camera_id(sim.mjx_model, camera)
    key = ("depth", cam, check_resolution(resolution), bool(include_drone))
    host = sim.scene()
    cache = host.fn_cache
    if key not in cache:
        exclude = () if include_drone else tuple(host.compiled.drone_body_ids)
        cache[key] = build_render_depth_fn(sim.mjx_model, cam, key[2], RENDERED_GROUPS, exclude)
    return cache[key](sim)
