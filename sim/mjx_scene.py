"""MJX side of the scene: the compiled models, pose copies, contact flags and the opt-in crash stage.

Poses go from the JAX state to MuJoCo only here (`xyzw_to_wxyz` is the one place where our
scalar-last quaternions become MuJoCo's scalar-first ones). A contact is a pair of collision
geoms with signed distance < 0, the same rule as the analytic checks in `sim.collision`; while
the scene holds nothing but the floor and the drones' spheres, those checks answer instead of MJX.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import numpy as np

from sim import collision, scene
from sim.params import drone_geometry, drone_table

if TYPE_CHECKING:
    import mujoco
    from mujoco import mjx

    from sim.sim import Sim
    from sim.state import SimData

_WXYZ = np.array([3, 0, 1, 2])


def xyzw_to_wxyz(quat: Any) -> Any:  # noqa: ANN401
    """Scalar-last [qx, qy, qz, qw] (ours) -> scalar-first [qw, qx, qy, qz] (MuJoCo); NumPy or JAX."""
    return quat[..., _WXYZ]


@dataclasses.dataclass(frozen=True)
class MjxScene:
    """A compiled scene and the jitted queries on it; rebuilt by `Sim.build_mjx`."""

    mj_model: mujoco.MjModel
    mjx_model: mjx.Model
    drone_mocap_ids: np.ndarray  # (D,) mocap index of each drone's body
    drone_body_ids: np.ndarray  # (D,) body id of each drone
    contact_geoms: np.ndarray  # (C, 2) geom ids of MJX's contact slots
    analytic: bool  # True when the analytic sphere checks give the same contacts
    sync: Callable[[jax.Array, jax.Array], mjx.Data]  # (pos, quat) (W, D, ...) -> batched, posed Data
    contact_dist: Callable[[mjx.Data], jax.Array]  # batched Data -> (W, C) signed distances [m]

    def body_contact_matrix(self, body_ids: np.ndarray) -> np.ndarray:
        """(C, len(body_ids)) bool: contact slot c involves a geom of body k."""
        geom_body = self.mj_model.geom_bodyid[self.contact_geoms]  # (C, 2)
        return np.any(geom_body[:, :, None] == np.asarray(body_ids)[None, None, :], axis=1)


def _is_analytic(m: mujoco.MjModel, drone: str, n_drones: int) -> bool:
    """Whether the collision geoms are exactly the floor plane and one default sphere per drone."""
    import mujoco

    active = set(np.nonzero((m.geom_contype | m.geom_conaffinity) != 0)[0].tolist())
    floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, scene.FLOOR)
    spheres = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"drone_sphere:{i}") for i in range(n_drones)]
    radius, center = drone_geometry(drone)["collision_sphere_radius"], drone_geometry(drone)["collision_sphere_center"]
    floor_ok = floor >= 0 and np.allclose(m.geom_pos[floor], [0, 0, drone_table()["world"]["floor_height"]])
    floor_ok = floor_ok and np.allclose(m.geom_quat[floor], [1, 0, 0, 0])
    spheres_ok = all(
        s >= 0 and np.isclose(m.geom_size[s, 0], radius) and np.allclose(m.geom_pos[s], center) for s in spheres
    )
    return floor_ok and spheres_ok and active == {floor, *spheres}


def compile_scene(spec: mujoco.MjSpec, drone: str, n_drones: int, device: jax.Device) -> MjxScene:
    """Compile `spec` for MuJoCo and MJX and build the jitted pose sync and contact query."""
    import mujoco
    from mujoco import mjx

    mj_model = spec.compile()
    body_ids = np.array([mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_BODY, scene.drone_body_name(i))
                         for i in range(n_drones)])  # fmt: skip
    if np.any(body_ids < 0):
        raise ValueError("sim.spec lost a drone body; drones must keep their names 'drone:i'")
    mocap_ids = mj_model.body_mocapid[body_ids]
    mjx_model = mjx.put_model(mj_model, device=device)
    template = mjx.make_data(mjx_model, device=device)

    def pose_one(pos: jax.Array, quat: jax.Array) -> mjx.Data:
        d = template.replace(
            mocap_pos=template.mocap_pos.at[mocap_ids].set(pos.astype(template.mocap_pos.dtype)),
            mocap_quat=template.mocap_quat.at[mocap_ids].set(xyzw_to_wxyz(quat).astype(template.mocap_quat.dtype)),
        )
        return mjx.camlight(mjx_model, mjx.com_pos(mjx_model, mjx.kinematics(mjx_model, d)))

    def dist_one(d: mjx.Data) -> jax.Array:
        return mjx.collision(mjx_model, d)._impl.contact.dist

    sync = jax.jit(jax.vmap(pose_one))
    contact_dist = jax.jit(jax.vmap(dist_one))
    # Slot order is fixed by the model; a jitted call reads it (eager collision takes seconds).
    geoms = np.asarray(jax.jit(lambda d: mjx.collision(mjx_model, d)._impl.contact.geom)(template))
    return MjxScene(
        mj_model=mj_model, mjx_model=mjx_model, drone_mocap_ids=np.asarray(mocap_ids), drone_body_ids=body_ids,
        contact_geoms=geoms.reshape(-1, 2), analytic=_is_analytic(mj_model, drone, n_drones), sync=sync,
        contact_dist=contact_dist,
    )  # fmt: skip


def analytic_drone_contacts(drone: str, pos: jax.Array, quat: jax.Array) -> jax.Array:
    """(W, D) bool: each drone's collision sphere touches the floor or another drone's sphere."""
    geom = drone_geometry(drone)
    radius = geom["collision_sphere_radius"]
    centers = collision.sphere_centers(pos, quat, jnp.asarray(geom["collision_sphere_center"], pos.dtype))
    floor_z = float(drone_table()["world"]["floor_height"])
    return collision.floor_contact(centers, radius, floor_z) | collision.drone_contact(centers, radius)


#: Jitted for `Sim.contacts`; the stage calls the plain function inside the jitted step.
analytic_drone_contacts_jit = jax.jit(analytic_drone_contacts, static_argnums=0)


def mjx_drone_contacts(mscene: MjxScene, pos: jax.Array, quat: jax.Array) -> jax.Array:
    """(W, D) bool: each drone's collision geoms touch anything, through MJX."""
    inc = jnp.asarray(mscene.body_contact_matrix(mscene.drone_body_ids))  # (C, D)
    touching = mscene.contact_dist(mscene.sync(pos, quat)) < 0  # (W, C)
    return jnp.any(touching[:, :, None] & inc[None], axis=1)


def make_crash_stage(drone: str, mscene: MjxScene | None) -> Callable[[SimData], SimData]:
    """Step stage that sets `states.crashed` (sticky until reset) for drones in contact.

    With obstacles in the scene (`mscene` not analytic) it runs MJX inside the step; otherwise the
    analytic sphere checks, which cost a few elementwise ops.
    """

    def crash_stage(data: SimData) -> SimData:
        s = data.states
        if mscene is None or mscene.analytic:
            hit = analytic_drone_contacts(drone, s.pos, s.quat)
        else:
            hit = mjx_drone_contacts(mscene, s.pos, s.quat)
        return data.replace(states=s.replace(crashed=s.crashed | hit))

    return crash_stage


def enable_crash_detection(sim: Sim) -> None:
    """Add the crash stage to `sim.step_pipeline` (after the floor clip) and a `crashed` flag to the state.

    Call it after the scene is final (`sim.build_mjx()`); obstacles added later are not seen by the
    stage until it is enabled again. `sim.reset()` clears the flags of the reset worlds.
    """
    host = sim.scene(build=False)
    mscene = host.get() if host is not None else None  # the spec was touched: compile it
    stage = make_crash_stage(sim.drone, mscene)
    pipeline = {k: v for k, v in sim.step_pipeline.items() if k != "crash"}
    keys = list(pipeline)
    at = keys.index("clip_floor") + 1 if "clip_floor" in keys else len(keys)
    items = list(pipeline.items())
    sim.step_pipeline = dict(items[:at] + [("crash", stage)] + items[at:])

    def with_flag(data: SimData) -> SimData:
        shape = data.states.pos.shape[:2]
        return data.replace(states=data.states.replace(crashed=jnp.zeros(shape, bool)))

    sim.default_data = with_flag(sim.default_data)
    if sim.data.states.crashed is None:
        sim.data = with_flag(sim.data)
    sim.build_step_fn()


class SceneHost:
    """What a `Sim` keeps of its scene: the editable spec, the compiled scene, caches, the renderer.

    Everything is built on first use, so `Sim()` never imports or compiles MuJoCo by itself.
    """

    def __init__(self, drone: str, n_drones: int, freq: int, device: jax.Device) -> None:
        self.drone, self.n_drones, self.device = drone, n_drones, device
        self.spec = scene.make_spec(drone, n_drones, freq)
        self.compiled: MjxScene | None = None
        self.fn_cache: dict[tuple, Any] = {}  # compiled queries of `compiled` (depth renderers)
        self.renderer: Any = None  # sim.render.SceneRenderer, created by the first render call
        self._synced: tuple[jax.Array, jax.Array, mjx.Data] | None = None

    def build(self) -> MjxScene:
        """(Re)compile the spec; drops everything derived from the previous model."""
        self.compiled = compile_scene(self.spec, self.drone, self.n_drones, self.device)
        self.fn_cache, self._synced = {}, None
        if self.renderer is not None:
            self.renderer.close()
            self.renderer = None
        return self.compiled

    def get(self) -> MjxScene:
        """Return the compiled scene, compiling it on first use."""
        return self.compiled if self.compiled is not None else self.build()

    def mjx_data(self, data: SimData) -> tuple[mjx.Data, SimData]:
        """Batched MJX data posed like `data`, and `data` flagged as synced.

        Poses are copied only when `data.core.mjx_synced` is False (the step and reset clear it) or
        the pose arrays are not the ones last copied (a user replaced `sim.data` by hand).
        """
        pos, quat = data.states.pos, data.states.quat
        cached = self._synced
        if cached is None or not bool(data.core.mjx_synced) or cached[0] is not pos or cached[1] is not quat:
            self._synced = cached = (pos, quat, self.get().sync(pos, quat))
        return cached[2], data.replace(core=data.core.replace(mjx_synced=jnp.array(True)))

    def close(self) -> None:
        """Close the renderer and viewer, if any."""
        if self.renderer is not None:
            self.renderer.close()
            self.renderer = None
