"""Scene, contacts and depth rays through MuJoCo MJX (issue 3)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from sim import Sim, scene
from sim.mjx_scene import enable_crash_detection, xyzw_to_wxyz
from sim.params import drone_geometry
from sim.sensors import build_render_depth_fn, camera_rays, render_depth

DRONE = "cf2x_L250"
GEOM = drone_geometry(DRONE)
RADIUS = GEOM["collision_sphere_radius"]
DEPTH_TOL = 1e-3  # [m] the bound for ray-measured distances to a known box


def set_pose(sim: Sim, pos, quat=None) -> None:
    pos = jnp.asarray(pos, sim.data.states.pos.dtype).reshape(sim.data.states.pos.shape)
    states = sim.data.states.replace(pos=pos)
    if quat is not None:
        states = states.replace(quat=jnp.asarray(quat, pos.dtype).reshape(sim.data.states.quat.shape))
    sim.data = sim.data.replace(states=states)


def add_box(sim: Sim, name: str, pos, half) -> None:
    body = sim.spec.worldbody.add_body(name=name, pos=list(pos))
    body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=list(half), rgba=[0.8, 0.7, 0.1, 1.0])


def force_mjx(sim: Sim) -> None:
    """Put a far-away obstacle in the scene, so that contacts go through MJX, not the analytic checks."""
    add_box(sim, "far_away", (50.0, 50.0, 5.0), (0.1, 0.1, 0.1))
    sim.build_mjx()
    assert not sim.scene().compiled.analytic


PATHS = ["analytic", "mjx"]


def make(path: str, **kw) -> Sim:
    sim = Sim(drone=DRONE, **kw)
    if path == "mjx":
        force_mjx(sim)
    return sim


@pytest.mark.parametrize("path", PATHS)
def test_landed_drone_touches_floor_hovering_does_not(path):
    sim = make(path, n_worlds=2)
    set_pose(sim, [[0.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # world 0 on the floor, world 1 hovering at 1 m
    np.testing.assert_array_equal(np.asarray(sim.contacts()), [True, False])
    np.testing.assert_array_equal(np.asarray(sim.contacts("drone:0")), [True, False])
    sim.close()


@pytest.mark.parametrize("path", PATHS)
def test_drone_drone_contact_at_1cm_not_at_1m(path):
    sim = make(path, n_worlds=4, n_drones=2)
    gap = 2 * RADIUS  # centre distance at which the spheres touch
    x1 = [0.01, 1.0, gap - 1e-3, gap + 1e-3]  # per world: 1 cm, 1 m, just inside, just outside
    pos = np.array([[[0.0, 0.0, 1.0], [x, 0.0, 1.0]] for x in x1])
    set_pose(sim, pos)
    expected = np.array([True, False, True, False])
    np.testing.assert_array_equal(np.asarray(sim.contacts()), expected)
    np.testing.assert_array_equal(np.asarray(sim.contacts("drones")), np.stack([expected, expected], -1))
    sim.close()


def test_analytic_and_mjx_contacts_agree_on_random_poses():
    n_worlds, n_drones = 64, 3
    rng = np.random.default_rng(0)
    pos = rng.uniform([-0.15, -0.15, -0.02], [0.15, 0.15, 0.12], (n_worlds, n_drones, 3))
    quat = rng.normal(size=(n_worlds, n_drones, 4))
    quat /= np.linalg.norm(quat, axis=-1, keepdims=True)
    analytic, mjx_sim = Sim(n_worlds=n_worlds, n_drones=n_drones), make("mjx", n_worlds=n_worlds, n_drones=n_drones)
    for sim in (analytic, mjx_sim):
        set_pose(sim, pos, quat)
    a, m = np.asarray(analytic.contacts("drones")), np.asarray(mjx_sim.contacts("drones"))
    assert 0.1 < a.mean() < 0.9  # both outcomes occur, so the comparison says something
    np.testing.assert_array_equal(a, m)


def box_sim(n_worlds: int = 2) -> Sim:
    """A 0.2 m cube centred at (1, 0, 0.5), attached through `sim.spec` as the seeds' smiley boxes are."""
    sim = Sim(n_worlds=n_worlds, drone=DRONE)
    box_spec = mujoco.MjSpec.from_string(
        '<mujoco><worldbody><body name="cube"><geom type="box" size=".1 .1 .1" rgba="1 .8 0 1"/></body>'
        "</worldbody></mujoco>"
    )
    frame = sim.spec.worldbody.add_frame()
    body = frame.attach_body(box_spec.body("cube"), "obstacle_", ":0")
    body.pos = [1.0, 0.0, 0.5]
    sim.build_mjx()
    sim.build_reset_fn()
    return sim


def test_box_added_through_spec_is_in_contacts():
    sim = box_sim(n_worlds=3)
    # Sphere centre 5 mm above the body origin; box face at x = 0.9. Gaps: -2 cm, +8 cm, and a touch from above.
    set_pose(sim, [[0.85, 0.0, 0.5], [0.75, 0.0, 0.5], [1.0, 0.0, 0.6 + RADIUS - 0.005 - 1e-3]])
    np.testing.assert_array_equal(np.asarray(sim.contacts("obstacle_cube:0")), [True, False, True])
    np.testing.assert_array_equal(np.asarray(sim.contacts("drones"))[:, 0], [True, False, True])
    np.testing.assert_array_equal(np.asarray(sim.contacts()), [True, False, True])
    sim.close()


@pytest.mark.parametrize("include_drone", [True, False])
def test_depth_rays_measure_the_box(include_drone):
    sim = box_sim(n_worlds=2)
    set_pose(sim, [[0.0, 0.0, 0.5], [0.4, 0.0, 0.5]])  # level, fpv camera looking along +x at the face x = 0.9
    width, height = 64, 48
    depth = np.asarray(render_depth(sim, "fpv_cam:0", (width, height), include_drone=include_drone))
    assert depth.shape == (2, height, width)
    fpv_x = GEOM["fpv_camera_pos"][0]
    dirs, _ = camera_rays(GEOM["fpv_camera_fovy_deg"], width, height)
    world_dirs = np.stack([-dirs[:, 2], -dirs[:, 0], dirs[:, 1]], -1)  # camera axes of a level drone
    for w, x in enumerate((0.0, 0.4)):
        t = (0.9 - x - fpv_x) / world_dirs[:, 0]
        y, z = t * world_dirs[:, 1], t * world_dirs[:, 2]
        on_face = ((np.abs(y) < 0.099) & (np.abs(z) < 0.099)).reshape(height, width)
        assert on_face.sum() >= 9
        np.testing.assert_allclose(depth[w][on_face], 0.9 - x - fpv_x, atol=DEPTH_TOL)
    sim.close()


def test_build_render_depth_fn_is_pure_and_matches_render_depth():
    sim = box_sim(n_worlds=2)
    set_pose(sim, [[0.0, 0.0, 0.5], [0.2, 0.1, 0.4]])
    fn = build_render_depth_fn(sim.mjx_model, "fpv_cam:0", (16, 12), geomgroup=(1, 1, 1, 0, 0, 0))
    via_sim = np.asarray(fn(sim))
    via_data = np.asarray(jax.jit(fn)(sim.mjx_data))
    np.testing.assert_array_equal(via_sim, via_data)
    np.testing.assert_allclose(via_sim, np.asarray(render_depth(sim, 0, (16, 12))), rtol=1e-6)
    assert not np.allclose(via_sim[0], via_sim[1])  # each world sees its own pose


def test_depth_rays_pass_through_drones_only_without_include_drone():
    sim = Sim(n_worlds=1, drone=DRONE)
    set_pose(sim, [0.0, 0.0, 0.5])
    cam = sim.mj_model.camera("track_cam:0").id
    with_drone = np.asarray(render_depth(sim, cam, (32, 24)))[0]
    without = np.asarray(render_depth(sim, cam, (32, 24), include_drone=False))[0]
    hit = with_drone < without - 0.05
    assert hit.any() and (~hit).any()
    track_dist = np.linalg.norm(GEOM["track_camera_pos"])
    assert np.all(np.abs(with_drone[hit] - track_dist) < 0.2)  # the drone sits ~1.1 m in front


def test_camera_rays_centre_axis_and_field_of_view():
    dirs, cos = camera_rays(90.0, 3, 3)
    np.testing.assert_allclose(dirs[4], [0.0, 0.0, -1.0], atol=1e-12)
    # top-left pixel centre: x = -2/3 tan(45), y = +2/3 tan(45)
    expected = np.array([-2 / 3, 2 / 3, -1.0])
    np.testing.assert_allclose(dirs[0], expected / np.linalg.norm(expected))
    np.testing.assert_allclose(cos, -dirs[:, 2])


def test_spec_layout_follows_geometry_table():
    sim = Sim(n_drones=3, drone="cf21B_500")
    m, geom = sim.mj_model, drone_geometry("cf21B_500")
    cams = [m.camera(i).name for i in range(m.ncam)]
    assert cams == ["fpv_cam:0", "track_cam:0", "fpv_cam:1", "track_cam:1", "fpv_cam:2", "track_cam:2", "global_cam"]
    for i in range(3):
        sphere = m.geom(f"drone_sphere:{i}")
        assert sphere.size[0] == pytest.approx(geom["collision_sphere_radius"])
        np.testing.assert_allclose(sphere.pos, geom["collision_sphere_center"])
        np.testing.assert_allclose(m.geom(f"drone_box:{i}").size, geom["collision_box_half_size"])
        assert m.body(f"drone:{i}").mocapid[0] == i
        np.testing.assert_allclose(m.camera(f"fpv_cam:{i}").fovy, geom["fpv_camera_fovy_deg"])
    assert m.cam_mode[m.camera("track_cam:0").id] == mujoco.mjtCamLight.mjCAMLIGHT_TRACKCOM


def test_mjx_camera_poses_follow_the_state():
    sim = Sim(n_worlds=2, drone=DRONE)
    yaw = np.pi / 2  # quaternion (xyzw) of a 90 deg yaw in world 1
    quat = [[0.0, 0.0, 0.0, 1.0], [0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)]]
    set_pose(sim, [[0.0, 0.0, 1.0], [1.0, 2.0, 1.0]], quat)
    d = sim.mjx_data
    fpv, track = sim.mj_model.camera("fpv_cam:0").id, sim.mj_model.camera("track_cam:0").id
    off = GEOM["fpv_camera_pos"][0]
    np.testing.assert_allclose(np.asarray(d.cam_xpos[:, fpv]), [[off, 0.0, 1.0], [1.0, 2.0 + off, 1.0]], atol=1e-6)
    # fpv looks along body +x (camera -z): world +x, then world +y after the yaw
    np.testing.assert_allclose(-np.asarray(d.cam_xmat[:, fpv, :, 2]), [[1, 0, 0], [0, 1, 0]], atol=1e-6)
    # the track camera keeps its world offset from the drone and does not turn with it
    np.testing.assert_allclose(np.asarray(d.cam_xpos[1, track]) - [1.0, 2.0, 1.0], GEOM["track_camera_pos"], atol=1e-6)
    np.testing.assert_allclose(np.asarray(d.cam_xmat[0, track]), np.asarray(d.cam_xmat[1, track]), atol=1e-6)


def test_quaternion_conversion_is_scalar_first_for_mujoco():
    np.testing.assert_array_equal(xyzw_to_wxyz(np.array([1.0, 2.0, 3.0, 4.0])), [4.0, 1.0, 2.0, 3.0])


def test_poses_sync_lazily_and_after_manual_edits():
    sim = Sim(n_worlds=1, drone=DRONE)
    set_pose(sim, [0.0, 0.0, 1.0])
    assert not bool(sim.data.core.mjx_synced)
    first = sim.mjx_data
    assert bool(sim.data.core.mjx_synced)
    assert sim.mjx_data is first  # nothing moved: no copy
    set_pose(sim, [0.0, 0.0, 2.0])  # a hand edit keeps the flag but replaces the pose arrays
    np.testing.assert_allclose(np.asarray(sim.mjx_data.mocap_pos[0, 0]), [0.0, 0.0, 2.0])
    sim.step(1)
    assert not bool(sim.data.core.mjx_synced)
    np.testing.assert_allclose(np.asarray(sim.mjx_data.mocap_pos[0, 0]), np.asarray(sim.data.states.pos[0, 0]))


def test_sim_builds_no_scene_until_asked():
    sim = Sim(n_worlds=2, drone=DRONE)
    sim.step(2)
    sim.contacts()
    assert sim.scene(build=False) is None  # contacts of floor and drones need no MuJoCo model
    assert isinstance(sim.spec, mujoco.MjSpec) and sim.scene().compiled is None


def test_box_collision_replaces_the_sphere():
    sim = Sim(n_worlds=1, drone=DRONE)
    set_pose(sim, [0.0, 0.0, 0.05])  # sphere bottom at -15 mm, box bottom at +30 mm
    assert bool(sim.contacts()[0])
    scene.set_box_collision(sim.spec, sim.n_drones)
    sim.build_mjx()
    assert not sim.scene().compiled.analytic
    assert not bool(sim.contacts()[0])
    set_pose(sim, [0.0, 0.0, GEOM["collision_box_half_size"][2] - 1e-3])
    assert bool(sim.contacts()[0])


def test_crash_stage_marks_contacts_and_reset_clears_them():
    sim = Sim(n_worlds=2, drone=DRONE)
    assert sim.data.states.crashed is None  # opt-in: absent by default
    enable_crash_detection(sim)
    set_pose(sim, [[0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    sim.step(1)
    np.testing.assert_array_equal(np.asarray(sim.data.states.crashed[:, 0]), [False, True])
    set_pose(sim, [[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    sim.step(1)
    np.testing.assert_array_equal(np.asarray(sim.data.states.crashed[:, 0]), [False, True])  # sticky
    sim.reset(np.array([False, True]))
    np.testing.assert_array_equal(np.asarray(sim.data.states.crashed[:, 0]), [False, False])


def test_crash_stage_sees_obstacles_through_mjx():
    sim = box_sim(n_worlds=2)
    enable_crash_detection(sim)
    set_pose(sim, [[0.85, 0.0, 0.5], [0.5, 0.0, 0.5]])
    sim.step(1)
    np.testing.assert_array_equal(np.asarray(sim.data.states.crashed[:, 0]), [True, False])


def test_bad_inputs_name_the_argument():
    sim = box_sim(n_worlds=1)
    with pytest.raises(ValueError, match="body='nope'"):
        sim.contacts("nope")
    with pytest.raises(ValueError, match="camera='nope'"):
        render_depth(sim, "nope", (8, 8))
    with pytest.raises(ValueError, match="camera=-1"):
        render_depth(sim, -1, (8, 8))
    with pytest.raises(ValueError, match="camera=99"):
        build_render_depth_fn(sim.mjx_model, 99, (8, 8))
    for bad in [(0, 8), (8, -1), (8,), (8.0, 8), "8x8"]:
        with pytest.raises(ValueError, match="resolution"):
            render_depth(sim, 0, bad)
    with pytest.raises(ValueError, match="world"):
        sim.render("rgb_array", world=3)
    sim.close()
    with pytest.raises(ValueError, match="close"):
        sim.render("rgb_array")
