"""Offscreen rendering through MuJoCo, depth parity with the ray caster, and the rendering examples."""

from __future__ import annotations

import functools
import os
import subprocess
import sys
from pathlib import Path

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from sim import Sim, scene
from sim.sensors import render_depth

ROOT = Path(__file__).resolve().parents[2]
W, H = 96, 72
# Depth parity tolerance [m]. Away from silhouettes both images sample the same surfaces at the
# same pixel centres, so what is left is (a) the depth buffer: one step of a 24-bit buffer at depth
# d is d^2 / (near * 2^24) with near = scene.NEAR_CLIP (0.2 mm at 1 m here); we allow 4 steps for the
# rounding of the two conversions; (b) MuJoCo draws spheres, capsules and ellipsoids as polygons:
# the deviation is at most r (1 - cos(pi / numslices)) = 1.6e-4 m for the largest drone part
# (prop radius 2.35 cm, 28 slices); 5e-4 m covers it.
TESSELLATION_TOL = 5e-4


def depth_tol(d: np.ndarray) -> np.ndarray:
    return TESSELLATION_TOL + 4.0 * d**2 / (scene.NEAR_CLIP * 2**24)


@functools.cache
def gl_problem() -> str | None:
    """None if an offscreen GL context can be made, else the reason."""
    try:
        m = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='1'/></worldbody></mujoco>")
        mujoco.Renderer(m, 8, 8).close()
    except Exception as e:  # noqa: BLE001
        return f"no OpenGL backend for offscreen rendering (MUJOCO_GL={os.environ.get('MUJOCO_GL')}): {e}"
    return None


@pytest.fixture(autouse=True)
def _needs_gl():
    if gl_problem():
        pytest.skip(gl_problem())


def box_scene(n_worlds: int = 1) -> Sim:
    sim = Sim(n_worlds=n_worlds)
    body = sim.spec.worldbody.add_body(name="box", pos=[1.0, 0.3, 0.4])
    body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.2, 0.1, 0.4], rgba=[0.9, 0.6, 0.1, 1.0])
    sim.build_mjx()
    return sim


def set_pos(sim: Sim, pos) -> None:
    pos = jnp.asarray(np.broadcast_to(np.asarray(pos, np.float32), sim.data.states.pos.shape))
    sim.data = sim.data.replace(states=sim.data.states.replace(pos=pos))


def test_rgb_has_requested_shape_and_content():
    sim = box_scene()
    set_pos(sim, [0.0, 0.0, 0.5])
    for cam in ("global_cam", "fpv_cam:0", "track_cam:0", -1, 0):
        img = sim.render("rgb_array", width=W, height=H, camera=cam)
        assert img.shape == (H, W, 3) and img.dtype == np.uint8
        assert img.std() > 5.0, cam
    rgb, depth = sim.render("rgbd_tuple", width=40, height=30, camera="global_cam")
    assert rgb.shape == (30, 40, 3) and depth.shape == (30, 40) and depth.dtype == np.float32
    sim.close()


def test_drone_appears_in_track_cam():
    with_drone, empty = Sim(), Sim()
    for g in list(empty.spec.geoms):  # the same scene without the drone's visuals
        if g.group == scene.VISUAL_GROUP:
            empty.spec.delete(g)
    empty.build_mjx()
    for sim in (with_drone, empty):
        set_pos(sim, [0.3, -0.2, 1.0])
    a = with_drone.render("rgb_array", W, H, camera="track_cam:0").astype(int)
    b = empty.render("rgb_array", W, H, camera="track_cam:0").astype(int)
    changed = np.abs(a - b).sum(-1) > 30
    assert changed.sum() >= 10
    rows, cols = np.nonzero(changed)  # the camera follows the drone: it sits near the image centre
    assert abs(rows.mean() - H / 2) < H / 4 and abs(cols.mean() - W / 2) < W / 4
    with_drone.close()
    empty.close()


@pytest.mark.parametrize("camera", ["global_cam", "track_cam:0", "fpv_cam:0"])
def test_ray_cast_depth_matches_mujoco_depth_render(camera):
    sim = box_scene(n_worlds=2)
    set_pos(sim, [[[0.3, 0.2, 0.5]], [[0.0, -0.4, 1.0]]])
    rays = np.asarray(render_depth(sim, camera, (W, H)))
    for world in range(2):
        mj = sim.render("depth_array", W, H, camera=camera, world=world)
        ray = rays[world]
        far = mj >= 0.99 * scene.FAR_CLIP  # MuJoCo: nothing drawn before the far plane
        # silhouettes: a pixel-centre ray and rasterised coverage may pick different surfaces. On a
        # plane 1/depth is affine in pixel coordinates, so a jump in its second difference marks them.
        inv = np.where(far, 0.0, 1.0 / ray)
        d2 = np.maximum(
            np.abs(inv[:-2, 1:-1] + inv[2:, 1:-1] - 2 * inv[1:-1, 1:-1]),
            np.abs(inv[1:-1, :-2] + inv[1:-1, 2:] - 2 * inv[1:-1, 1:-1]),
        )
        jump = np.pad(d2 > 0.01 * inv[1:-1, 1:-1], 1)
        edge = np.lib.stride_tricks.sliding_window_view(np.pad(jump, 1), (3, 3)).any((-1, -2))
        edge[[0, -1], :] = edge[:, [0, -1]] = True  # no second difference on the border
        assert edge.mean() < 0.3, edge.mean()
        np.testing.assert_array_equal(far[~edge], ~(ray[~edge] < scene.FAR_CLIP))
        keep = ~far & ~edge
        assert keep.mean() > 0.3
        err = np.abs(mj - ray)[keep]
        assert np.all(err <= depth_tol(ray[keep])), (err.max(), np.median(err))
    sim.close()


def test_render_bad_input_and_close():
    sim = Sim()
    with pytest.raises(ValueError, match="camera='nope'"):
        sim.render("rgb_array", camera="nope")
    with pytest.raises(ValueError, match="camera=7"):
        sim.render("rgb_array", camera=7)
    with pytest.raises(ValueError, match="width"):
        sim.render("rgb_array", width=0)
    with pytest.raises(ValueError, match="height"):
        sim.render("rgb_array", height=-3)
    with pytest.raises(ValueError, match="mode='video'"):
        sim.render("video")
    sim.render("rgb_array", 16, 16)
    sim.close()
    with pytest.raises(ValueError, match="close"):
        sim.render("rgb_array", 16, 16)


@pytest.mark.parametrize("example,args", [("cameras.py", ["--frames", "5"]), ("raycasting.py", [])])
def test_rendering_examples_run_headless(example, args, tmp_path):
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=str(ROOT))
    env.setdefault("MUJOCO_GL", "egl")
    out = tmp_path / "out.png"
    cmd = [sys.executable, str(ROOT / "examples" / "rendering" / example), *args, "--save", str(out)]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert out.stat().st_size > 1000
    from PIL import Image

    img = np.asarray(Image.open(out))
    assert img.ndim == 3 and img.std() > 5.0


def test_human_mode_without_display_says_so(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    if not sys.platform.startswith("linux"):
        pytest.skip("the display check applies to Linux")
    sim = Sim()
    with pytest.raises(RuntimeError, match="display"):
        sim.render("human")
    sim.close()
