"""The MuJoCo scene of a `Sim`, built with `mujoco.MjSpec`: floor, lights, cameras and one mocap body per drone.

The JAX dynamics move the drones; MuJoCo only sees them as mocap bodies whose poses are copied in
when a contact, depth or render query needs them (`sim.mjx_scene`). Users extend the scene through
`sim.spec` and then call `sim.build_mjx()`.

Naming: drone i is body ``drone:i`` with geoms ``drone_sphere:i`` (collision, active by default),
``drone_box:i`` (collision, off unless `set_box_collision`), visual primitives ``drone_<part>:i``,
and cameras ``fpv_cam:i`` (first person, fixed to the body) and ``track_cam:i`` (follows the
drone's centre of mass with a fixed orientation). Camera ids: ``fpv_cam:i`` = 2 i,
``track_cam:i`` = 2 i + 1, then ``global_cam`` = 2 n_drones; id -1 is MuJoCo's free camera.

Geom groups: 0 scene (floor), 2 drone visuals, 3 drone collision geoms. MuJoCo renders groups 0-2
by default, so collision geoms are invisible in images but can be ray-cast (`sim.sensors`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from sim.params import drone_geometry, drone_table
from sim.state import grid_positions

if TYPE_CHECKING:
    import mujoco

FLOOR = "floor"
GLOBAL_CAM = "global_cam"
#: Body with one slide joint and no geoms: MJX's kinematics cannot scan a model without DoFs.
MJX_ANCHOR = "mjx_anchor"
VISUAL_GROUP, COLLISION_GROUP = 2, 3
#: Largest offscreen image the compiled model allows [px]; mujoco.Renderer refuses bigger ones.
MAX_RENDER_SIZE = (1920, 1080)
#: Clip planes of MuJoCo's renderer [m]; ray-cast depth (`sim.sensors`) has no clipping.
NEAR_CLIP, FAR_CLIP = 0.005, 100.0

_SPHERE_RGBA = (0.9, 0.3, 0.2, 0.3)
_BOX_RGBA = (0.2, 0.3, 0.9, 0.3)
_HIDDEN = (0.0, 0.0, 0.0, 0.0)  # alpha 0: MJX's ray casting skips the geom as well


def drone_body_name(i: int) -> str:
    """Name of drone i's mocap body."""
    return f"drone:{i}"


def _geom_type(name: str) -> Any:  # noqa: ANN401
    import mujoco

    return getattr(mujoco.mjtGeom, f"mjGEOM_{name.upper()}")


def _look_at_xyaxes(pos: np.ndarray, target: np.ndarray) -> list[float]:
    """MJCF xyaxes of a camera at `pos` looking at `target` with the image's up close to world z."""
    z = (pos - target) / np.linalg.norm(pos - target)  # MuJoCo cameras look along -z
    x = np.cross([0.0, 0.0, 1.0], z)
    x /= np.linalg.norm(x)
    return [*x, *np.cross(z, x)]


def _add_world(spec: mujoco.MjSpec) -> None:
    """Floor with a checker texture, sky, two lights."""
    import mujoco

    spec.add_texture(
        name="sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX, builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
        rgb1=[0.55, 0.7, 0.9], rgb2=[0.1, 0.15, 0.25], width=256, height=256,
    )  # fmt: skip
    spec.add_texture(
        name="grid", type=mujoco.mjtTexture.mjTEXTURE_2D, builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
        rgb1=[0.25, 0.28, 0.3], rgb2=[0.4, 0.43, 0.46], width=256, height=256, mark=mujoco.mjtMark.mjMARK_EDGE,
        markrgb=[0.6, 0.6, 0.6],
    )  # fmt: skip
    mat = spec.add_material(name="grid", texrepeat=[1.0, 1.0], texuniform=True, reflectance=0.1)
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "grid"
    floor_z = float(drone_table()["world"]["floor_height"])
    # size 0 0: an infinite plane for contacts, rendering and rays alike.
    spec.worldbody.add_geom(
        name=FLOOR, type=_geom_type("plane"), size=[0.0, 0.0, 0.05], pos=[0.0, 0.0, floor_z], material="grid"
    )
    spec.worldbody.add_light(name="sun", pos=[0.0, 0.0, 5.0], dir=[0.0, 0.0, -1.0], diffuse=[0.6, 0.6, 0.6])
    spec.worldbody.add_light(name="fill", pos=[-3.0, -3.0, 4.0], dir=[0.5, 0.5, -0.7], diffuse=[0.3, 0.3, 0.3])


def _add_visuals(body: mujoco.MjsBody, geom: dict[str, Any], i: int, platform: dict[str, Any]) -> None:
    """Hull box, two diagonal arms, four prop discs and a heading marker, sized from the geometry table."""
    motors = np.asarray(geom["prop_positions"], dtype=float)
    reach = float(np.linalg.norm(motors[0, :2]))  # centre to prop axis [m]
    half_z = float(geom["collision_box_half_size"][2])
    hull = [0.35 * reach, 0.25 * reach, 0.3 * half_z]
    prop_r = float(platform.get("prop_radius", 0.5 * reach))

    def add(part: str, kind: str, rgba: tuple[float, ...], **kw: Any) -> None:  # noqa: ANN401
        body.add_geom(
            name=f"drone_{part}:{i}", type=_geom_type(kind), rgba=list(rgba), contype=0, conaffinity=0,
            group=VISUAL_GROUP, mass=0.0, **kw,
        )  # fmt: skip

    add("hull", "box", (0.15, 0.15, 0.17, 1.0), size=hull)
    arm_r = 0.06 * reach
    for k, (a, b) in enumerate(((0, 2), (1, 3))):
        add(f"arm{k}", "capsule", (0.2, 0.2, 0.22, 1.0), size=[arm_r, 0, 0],
            fromto=[*motors[a, :2], 0.0, *motors[b, :2], 0.0])  # fmt: skip
    for k, p in enumerate(motors):
        # Front props red. Opaque: MuJoCo writes no depth for transparent geoms, rays would disagree.
        rgba = (0.85, 0.2, 0.2, 1.0) if p[0] > 0 else (0.8, 0.8, 0.85, 1.0)
        add(f"prop{k}", "ellipsoid", rgba, size=[prop_r, prop_r, 0.08 * prop_r], pos=list(p))
    add("nose", "sphere", (0.9, 0.7, 0.1, 1.0), size=[0.6 * hull[1]], pos=[hull[0], 0.0, 0.0])


def _add_drone(spec: mujoco.MjSpec, drone: str, i: int, pos: np.ndarray) -> None:
    """Mocap body of drone i: inertial, collision sphere and box, visuals, fpv and track cameras."""
    import mujoco

    geom = drone_geometry(drone)
    body = spec.worldbody.add_body(name=drone_body_name(i), mocap=True, pos=list(pos))
    # Explicit inertial so that the body's centre of mass, which track_cam follows, is its origin.
    body.explicitinertial = True
    body.mass, body.inertia, body.ipos = geom["xml_mass"], list(geom["xml_diag_inertia"]), [0.0, 0.0, 0.0]
    body.add_geom(
        name=f"drone_sphere:{i}", type=_geom_type("sphere"), size=[geom["collision_sphere_radius"], 0, 0],
        pos=list(geom["collision_sphere_center"]), rgba=list(_SPHERE_RGBA), group=COLLISION_GROUP,
        contype=1, conaffinity=1, condim=1, mass=0.0,
    )  # fmt: skip
    body.add_geom(
        name=f"drone_box:{i}", type=_geom_type("box"), size=list(geom["collision_box_half_size"]),
        pos=list(geom["collision_box_center"]), rgba=list(_HIDDEN), group=COLLISION_GROUP,
        contype=0, conaffinity=0, condim=1, mass=0.0,
    )  # fmt: skip
    _add_visuals(body, geom, i, drone_table()["drone"][drone].get("platform", {}))
    fpv = body.add_camera(name=f"fpv_cam:{i}", pos=list(geom["fpv_camera_pos"]), fovy=geom["fpv_camera_fovy_deg"])
    fpv.alt.type = mujoco.mjtOrientation.mjORIENTATION_EULER
    fpv.alt.euler = list(geom["fpv_camera_euler_deg"])  # degrees: the spec's compiler default
    track = body.add_camera(name=f"track_cam:{i}", pos=list(geom["track_camera_pos"]),
                            mode=mujoco.mjtCamLight.mjCAMLIGHT_TRACKCOM)  # fmt: skip
    track.alt.type = mujoco.mjtOrientation.mjORIENTATION_XYAXES
    track.alt.xyaxes = list(geom["track_camera_xyaxes"])


def make_spec(drone: str, n_drones: int, freq: int) -> mujoco.MjSpec:
    """Build a fresh scene spec: world, `n_drones` drones on the start grid, a global camera, the MJX anchor."""
    import mujoco

    spec = mujoco.MjSpec()
    spec.modelname = "crazyflow_envs"
    spec.compiler.degree = True
    spec.option.timestep = 1.0 / freq
    spec.copy_during_attach = True  # attached bodies are copied, so user specs stay reusable
    spec.visual.global_.offwidth, spec.visual.global_.offheight = MAX_RENDER_SIZE
    # Fixed extent: MuJoCo scales the clip planes with it, and drone cameras need a near plane of mm.
    spec.stat.extent, spec.stat.center = 2.0, [0.0, 0.0, 0.5]
    spec.visual.map.znear, spec.visual.map.zfar = NEAR_CLIP / 2.0, FAR_CLIP / 2.0
    _add_world(spec)
    start = grid_positions(n_drones)
    for i in range(n_drones):
        _add_drone(spec, drone, i, start[i])
    # Reach of the swarm plus the track camera offset decides where the overview camera sits.
    span = float(np.max(np.abs(start[:, :2]))) + 2.0 * abs(drone_geometry(drone)["track_camera_pos"][0])
    cam_pos = np.array([-span, -span, 0.8 * span + 0.5])
    mount = spec.worldbody.add_body(name="global_cam_mount")
    cam = mount.add_camera(name=GLOBAL_CAM, pos=list(cam_pos), fovy=60.0)
    cam.alt.type = mujoco.mjtOrientation.mjORIENTATION_XYAXES
    cam.alt.xyaxes = _look_at_xyaxes(cam_pos, np.array([0.0, 0.0, 0.3]))
    anchor = spec.worldbody.add_body(name=MJX_ANCHOR)
    anchor.explicitinertial = True
    anchor.mass, anchor.inertia = 1.0, [1e-3, 1e-3, 1e-3]
    anchor.add_joint(name=MJX_ANCHOR, type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0.0, 0.0, 1.0])
    return spec


def set_box_collision(spec: mujoco.MjSpec, n_drones: int, enable: bool = True) -> None:
    """Use each drone's collision box instead of its sphere (or back); call `sim.build_mjx()` afterwards."""
    for i in range(n_drones):
        on, off = (spec.geom(f"drone_box:{i}"), spec.geom(f"drone_sphere:{i}"))[:: 1 if enable else -1]
        on.contype = on.conaffinity = 1
        off.contype = off.conaffinity = 0
        on.rgba = list(_BOX_RGBA if enable else _SPHERE_RGBA)
        off.rgba = list(_HIDDEN)
