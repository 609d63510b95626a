"""The rig: scene composition, rendering/compositing, protocol, ground truth, inputs."""
import dataclasses
import json

import numpy as np
import pytest

import sim.envs as envs
from evgrasp.camera import DAVIS240, R_MJCAM_FROM_CV
from evgrasp.markers import led_on
from sim.envs import GraspRig, RigConfig, compose
from sim.envs.leds import LED_COLOURS, rgb_to_intensity
from sim.envs.parts import ARM_BASE_POS_M
from sim.envs.rig import STEP_NAMES, widen_grasps

import mujoco


@pytest.fixture(scope="module")
def rig():
    return GraspRig(RigConfig.smoke(object_name="torus_00"), seed=3)


@pytest.fixture(scope="module")
def clean_rig():
    """The clean world (realism "clean"): exact compositing and exactly periodic motion."""
    return GraspRig(RigConfig.smoke(object_name="torus_00", realism="clean"), seed=3)


def test_public_api():
    from sim.envs import leds, motion, parts, rig as rig_module

    for mod in (envs, rig_module, motion, leds, parts):
        for name in mod.__all__:
            assert hasattr(mod, name), (mod.__name__, name)


def _led_times(rig, n_per_step=6):
    ts = []
    for s in rig.steps:
        if s.leds is not None:
            ts += list(np.linspace(s.t_start_us, s.t_end_us - 1, n_per_step).astype(np.int64))
    return ts


def test_led_projection_matches_segmentation_centroid(rig):
    """Projected LED centre vs the centroid of that LED's pixels in a segmentation render,
    at moving camera poses across both LED steps (issue 2: within 0.5 px)."""
    f = rig.camera.focal_px
    W, H = rig.camera.width, rig.camera.height
    checked, errs = 0, []
    for t in _led_times(rig):
        seg = rig.render_segmentation(t)
        gt = rig.ground_truth([t])
        which = rig.step_at(t).leds
        P = gt["cam_pose"][0]
        for k in range(4):
            uv = gt["led_px"][0, k]
            if not gt["led_visible"][0, k] or not (3 <= uv[0] <= W - 4 and 3 <= uv[1] <= H - 4):
                continue
            ys, xs = np.nonzero(seg == rig.leds.geom[which][k])
            z = (rig.led_world[which][k] - P[:3, 3]) @ P[:3, 2]
            area = np.pi * (f * rig.config.led_radius_m / z) ** 2
            if len(xs) < 0.7 * area:  # partly hidden behind the object: centroid is biased
                continue
            errs.append(np.hypot(xs.mean() - uv[0], ys.mean() - uv[1]))
            checked += 1
    assert checked >= 20
    assert max(errs) < 0.5, max(errs)


def test_visibility_agrees_with_depth(rig):
    """led_visible (by ray casting) vs the depth render at the LED's pixel."""
    agree = n = 0
    for t in _led_times(rig, 4):
        depth = rig.render_depth(t)
        gt = rig.ground_truth([t])
        P = gt["cam_pose"][0]
        which = rig.step_at(t).leds
        for k in range(4):
            u, v = np.rint(gt["led_px"][0, k]).astype(int)
            if not (0 <= u < rig.camera.width and 0 <= v < rig.camera.height):
                assert not gt["led_visible"][0, k]
                continue
            z = (rig.led_world[which][k] - P[:3, 3]) @ P[:3, 2]
            seen = abs(depth[v, u] - z) < 1e-3
            agree += seen == gt["led_visible"][0, k]
            n += 1
    assert n >= 10 and agree == n


def test_pinocchio_camera_pose_equals_mujoco(rig):
    """Same MJCF, two kinematics engines: 1e-6 m / 1e-6 rad at random joint angles."""
    rng = np.random.default_rng(0)
    m, d = rig.model, rig.data
    for _ in range(20):
        q = rng.uniform(-np.pi, np.pi, 6)
        d.qpos[:] = rig.qpos[0]
        d.qpos[rig.arm.qadr] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_camlight(m, d)
        R_mj = d.cam_xmat[rig.arm.cam_id].reshape(3, 3) @ R_MJCAM_FROM_CV
        T_pin = rig.ik.camera_pose(q)
        assert np.abs(T_pin[:3, 3] - d.cam_xpos[rig.arm.cam_id]).max() < 1e-6
        dR = T_pin[:3, :3].T @ R_mj
        angle = np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1))
        assert angle < 1e-6


def _dh_fk(q):
    """UR5 forward kinematics from the standard DH table (Universal Robots)."""
    d = [0.089159, 0, 0, 0.10915, 0.09465, 0.0823]
    a = [0, -0.425, -0.39225, 0, 0, 0]
    alpha = [np.pi / 2, 0, 0, np.pi / 2, -np.pi / 2, 0]
    T = np.eye(4)
    for i in range(6):
        ct, st, ca, sa = np.cos(q[i]), np.sin(q[i]), np.cos(alpha[i]), np.sin(alpha[i])
        T = T @ np.array([[ct, -st * ca, st * sa, a[i] * ct], [st, ct * ca, -ct * sa, a[i] * st],
                          [0, sa, ca, d[i]], [0, 0, 0, 1]])
    return T


def test_arm_matches_ur5_dh_parameters(rig):
    m, d = rig.model, rig.data
    site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "ur5/flange")
    rng = np.random.default_rng(1)
    for _ in range(10):
        q = rng.uniform(-np.pi, np.pi, 6)
        d.qpos[rig.arm.qadr] = q
        mujoco.mj_kinematics(m, d)
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = d.site_xmat[site].reshape(3, 3), d.site_xpos[site]
        # The DH base frame is the frame the arm is mounted in (ur5.xml's base body is turned
        # 180 deg about z inside it, as ur_description's base_link is from base).
        T_mount = np.eye(4)
        T_mount[:3, 3] = ARM_BASE_POS_M
        np.testing.assert_allclose(np.linalg.inv(T_mount) @ T, _dh_fk(q), atol=1e-9)


def test_compose_equals_brute_force_render(clean_rig):
    rig = clean_rig
    rng = np.random.default_rng(5)
    ts = list(rng.integers(0, rig.duration_us, 8)) + _led_times(rig, 2)
    for t in ts:
        L = rig.layers(int(t))
        for _ in range(3):
            state = rng.random(4) < 0.5
            np.testing.assert_array_equal(compose(L, state), rig.intensity(int(t), state))
        np.testing.assert_array_equal(compose(L, rig.led_state(int(t))), rig.intensity(int(t)))


def test_led_pixels_are_exact_and_scene_never_saturates(rig):
    t = _led_times(rig)[2]
    lit = rig.render_rgb(t, np.ones(4, bool))
    dark = rig.render_rgb(t, np.zeros(4, bool))
    seg = rig.render_segmentation(t)
    led_px = np.isin(seg, rig.leds.geom[rig.step_at(t).leds])
    assert led_px.any()
    assert dark[~led_px].max() < 255 and lit[~led_px].max() < 255
    assert dark[~led_px].reshape(-1, 3).sum(-1).min() > 0  # no scene pixel is pure black
    assert np.all(dark[led_px] == 0)
    for k, g in enumerate(rig.leds.geom[rig.step_at(t).leds]):
        np.testing.assert_array_equal(lit[seg == g], np.broadcast_to(LED_COLOURS[k] * 255, lit[seg == g].shape))


def test_rgb_to_intensity_hand_values():
    rgb = np.array([[[255, 255, 254], [0, 0, 0], [255, 0, 0], [255, 255, 0]]], dtype=np.uint8)
    on = np.array([5, 6, 7, 8], dtype=np.float32)
    y, lid = rgb_to_intensity(rgb, 0.5, on, 0.25)
    srgb = 254 / 255
    lin = ((srgb + 0.055) / 1.055) ** 2.4
    assert y[0, 0] == pytest.approx(0.5 * (0.2126 + 0.7152 + 0.0722 * lin), rel=1e-6)
    assert y[0, 1] == 0.25 and y[0, 2] == 5 and y[0, 3] == 8
    assert lid.tolist() == [[-1, -1, 0, 3]]


def test_protocol_steps_and_led_state(rig):
    c = rig.config
    assert [s.name for s in rig.steps] == list(STEP_NAMES)
    assert rig.steps[0].t_start_us == 0 and rig.duration_us == rig.steps[-1].t_end_us
    assert [s.lighting for s in rig.steps] == [c.led_lighting, c.led_lighting, "dark", "bright"]
    assert [s.leds for s in rig.steps] == ["good", "bad", None, None]
    for a, b in zip(rig.steps[:-1], rig.steps[1:]):
        assert b.t_start_us - a.t_end_us == round(c.gap_s * 1e6)
    for s in rig.steps:
        assert s.t_end_us - s.t_start_us >= 2 * round(c.motion_period_s * 1e6)
    t = np.arange(0, rig.duration_us, 37)
    state = rig.led_state(t)
    for k in range(4):  # reference: the blink law inside LED steps, off elsewhere
        ref = np.array([bool(led_on(ti, rig.led_periods_us[k], rig.led_phase_us[k]))
                        and rig.step_at(ti) is not None and rig.step_at(ti).leds is not None for ti in t[::50]])
        np.testing.assert_array_equal(state[::50, k], ref)


def test_led_switch_times_are_every_change(rig):
    s = rig.steps[0]
    for t0, t1 in ((s.t_end_us - 30000, s.t_end_us + 1000), (s.t_start_us - 2000, s.t_start_us + 9000), (-10, 50)):
        t = np.arange(t0 - 1, t1)
        st = rig.led_state(t)
        changes = t[1:][np.any(st[1:] != st[:-1], axis=1)]
        np.testing.assert_array_equal(rig.led_switch_times_us(t0, t1), changes)


def test_ground_truth_shapes_and_nan_outside_led_steps(rig):
    t = np.arange(0, rig.duration_us, 50000)
    gt = rig.ground_truth(t)
    G = len(rig.grasps_world)
    assert gt["cam_pose"].shape == (len(t), 4, 4) and gt["joints"].shape == (len(t), 6)
    assert gt["object_pose"].shape == (len(t), 7) and gt["grasps_px"].shape == (len(t), G, 4, 2)
    in_led = np.array([rig.step_at(ti) is not None and rig.step_at(ti).leds is not None for ti in t])
    assert np.isnan(gt["led_px"][~in_led]).all() and not gt["led_visible"][~in_led].any()
    assert np.isfinite(gt["led_px"][in_led]).all()
    np.testing.assert_allclose(np.linalg.norm(gt["object_pose"][:, 3:], axis=1), 1.0, atol=1e-9)
    # the object rests on the table: bottom stays at z = 0 within the contact tolerance
    assert np.abs(gt["object_pose"][:, 2]).max() < 2e-3
    # LED world positions are the chosen grasps' corners, lifted to the LED top
    for w, i in rig.grasp_index.items():
        np.testing.assert_allclose(rig.led_world[w][:, :2], rig.grasps_world[i][:, :2])
    assert rig.grasps_good[rig.grasp_index["good"]] and not rig.grasps_good[rig.grasp_index["bad"]]


def test_motion_is_periodic_in_steady_state(clean_rig):
    rig = clean_rig
    T = rig.motion_period_us
    t = np.arange(0, rig.duration_us - T, 10000)
    a, b = rig.ground_truth(t)["joints"], rig.ground_truth(t + T)["joints"]
    # 1e-4 rad moves the image by < 0.03 px (f = 243 px): steady state from t = 0 on.
    assert np.abs(a - b).max() < 1e-4


def test_interpolation_between_physics_steps(rig):
    t = 1_000_000 + rig.dt_us // 2
    j = rig.ground_truth([t - rig.dt_us // 2, t, t + rig.dt_us // 2])["joints"]
    np.testing.assert_allclose(j[1], 0.5 * (j[0] + j[2]), atol=1e-12)


def test_same_seed_same_everything():
    cfg = RigConfig.smoke(object_name="mug_01")
    a, b = GraspRig(cfg, seed=11), GraspRig(cfg, seed=11)
    c = GraspRig(cfg, seed=12)
    np.testing.assert_array_equal(a.qpos, b.qpos)
    np.testing.assert_array_equal(a.led_phase_us, b.led_phase_us)
    np.testing.assert_array_equal(a.grasps_world, b.grasps_world)
    assert a.grasp_index == b.grasp_index
    t = np.arange(0, a.duration_us, 20000)
    ga, gb = a.ground_truth(t), b.ground_truth(t)
    for k in ga:
        np.testing.assert_array_equal(ga[k], gb[k])
    assert a.config_dict() == b.config_dict()
    assert not np.array_equal(a.led_phase_us, c.led_phase_us) or a.grasp_index != c.grasp_index


def test_config_dict_is_json_and_complete(rig):
    d = rig.config_dict()
    s = json.dumps(d)
    assert json.loads(s)["led_periods_us"] == list(rig.led_periods_us)
    for f in dataclasses.fields(RigConfig):
        assert f.name in d


def test_no_mujoco_warnings(rig):
    assert rig.warnings == {}
    assert all(w.number == 0 for w in rig.data.warning)


@pytest.mark.parametrize("kw, what", [
    (dict(object_name="no_such_object"), "unknown object"),
    (dict(led_periods_us=(3000, 0, 4400, 5000)), "positive"),
    (dict(led_periods_us=(3000, 3000, 4400, 5000)), "distinct"),
    (dict(led_periods_us=(3000, 3800, 4400)), "four"),
    (dict(camera="davis"), "CameraModel"),
    (dict(periods_per_step=1), "periods_per_step"),
    (dict(led_lighting="dim"), "led_lighting"),
    (dict(motion_period_s=0.0), "motion_period_s"),
    (dict(n_good_grasps=0), "n_good_grasps"),
    (dict(n_bad_grasps=2.5), "n_bad_grasps"),
])
def test_bad_config_one_line_error(kw, what):
    with pytest.raises(ValueError) as e:
        RigConfig(**kw)
    assert what in str(e.value) and "\n" not in str(e.value)


def test_one_period_per_step_only_without_led_steps():
    """The LED steps' synchronisation (eq. 1) needs two periods each; object-only protocols may record one,
    and the episode is then half as long: two steps of one 2 s period plus the gap between them."""
    one, two = RigConfig.detector(periods_per_step=1), RigConfig.detector()
    assert two.duration_us - one.duration_us == 2 * int(round(one.motion_period_s * 1e6))
    with pytest.raises(ValueError, match="LED steps"):
        RigConfig(periods_per_step=1)
    with pytest.raises(ValueError, match=">= 1"):
        RigConfig.detector(periods_per_step=0)


def test_zero_resolution_one_line_error():
    with pytest.raises(ValueError) as e:
        RigConfig(camera=dataclasses.replace(DAVIS240, width=0))
    assert "resolution" in str(e.value) and "\n" not in str(e.value)


def test_bad_mesh_folders(tmp_path):
    with pytest.raises(ValueError) as e:
        RigConfig(object_name="x", mesh_dir=str(tmp_path / "missing"))
    assert "\n" not in str(e.value)
    with pytest.raises(ValueError) as e:
        RigConfig(object_name="x", mesh_dir=str(tmp_path))  # empty folder
    assert "\n" not in str(e.value)


def test_out_of_reach_one_line_error():
    with pytest.raises(ValueError) as e:
        GraspRig(RigConfig.smoke(camera_height_m=1.6), seed=0)
    assert "reach" in str(e.value) and "\n" not in str(e.value)


def test_time_outside_episode_is_an_error(rig):
    with pytest.raises(ValueError):
        rig.ground_truth([rig.duration_us + 1])


def test_widen_grasps_moves_grasping_edges_apart():
    c = np.array([[[0, 0, 0], [0, 1, 0], [2, 0, 0], [2, 1, 0]]], dtype=float)  # LED1->LED3 along +x
    w = widen_grasps(c, 0.5)
    np.testing.assert_allclose(w[0, :, 0], [-0.5, -0.5, 2.5, 2.5])
    np.testing.assert_allclose(w[0, :, 1], c[0, :, 1])


def test_config_duration_matches_rig(rig):
    assert rig.config.duration_us == rig.duration_us


def test_led_layout_meets_min_visible_and_matches_ground_truth(rig):
    """The placed layouts meet led_min_visible where a candidate of their class does (else they are
    the best least-seen one), led_visibility is the brute-force ray visibility of the placed LEDs,
    and it agrees with led_visible over the step."""
    need = rig.config.led_min_visible
    times = np.arange(40) * (rig.motion_period_us // 40)
    for which, good in (("good", True), ("bad", False)):
        i = rig.grasp_index[which]
        assert rig.grasps_good[i] == good
        pts = rig.led_world[which] - [0.0, 0.0, 1e-4]
        per_led = rig.point_visibility(pts, times)
        np.testing.assert_allclose(rig.led_visibility[which], per_led)
        cls = np.flatnonzero(rig.grasps_good == good)
        least = np.array([rig.point_visibility(rig._led_candidates[j] - [0.0, 0.0, 1e-4], times).min() for j in cls])
        assert per_led.min() >= need or per_led.min() == least.max()
        step = next(s for s in rig.steps if s.leds == which)
        t = np.arange(step.t_start_us, step.t_end_us, 5000)
        seen = rig.ground_truth(t)["led_visible"].mean(axis=0)
        assert np.abs(seen - per_led).max() < 0.15


def test_led_min_visible_is_validated():
    with pytest.raises(ValueError, match="led_min_visible"):
        RigConfig(led_min_visible=1.5)


@pytest.mark.parametrize("backend", ["bogus", "osmesa"])
def test_missing_gl_backend_one_line_error(backend):
    """A backend that cannot load fails on import with one line naming the fix (osmesa may
    be installed on some machines: then it simply works)."""
    import os
    import subprocess
    import sys

    env = dict(os.environ, MUJOCO_GL=backend)
    p = subprocess.run([sys.executable, "-c", "import sim.envs"], env=env, capture_output=True, text=True,
                       timeout=120)
    if p.returncode == 0:
        assert backend != "bogus"
        return
    last = p.stderr.strip().splitlines()[-1]
    assert last.startswith("RuntimeError:") and "MUJOCO_GL=egl or osmesa" in last


def _episode_ok(name):
    r = GraspRig(RigConfig.smoke(object_name=name), seed=0)  # raises on MuJoCo warnings / object off the table
    assert r.warnings == {}
    pose = r.ground_truth(np.arange(0, r.duration_us, 100_000))["object_pose"]
    assert np.abs(pose[:, 2]).max() < 2e-3  # bottom stays on the table top (contact tolerance)
    assert np.abs(pose[:, :2] - pose[0, :2]).max() < 1e-3  # no sliding while the arm moves
    assert r.grasps_good.any() and (~r.grasps_good).any()


@pytest.mark.parametrize("name", ["bowl_01", "glue_gun_02", "l_shape_03", "spatula_04"])
def test_sample_objects_build_settle_and_stay(name):
    _episode_ok(name)


@pytest.mark.slow
@pytest.mark.parametrize("name", envs.OBJECT_NAMES)
def test_every_object_builds_settles_and_stays(name):
    _episode_ok(name)


def test_skipping_hidden_groups_changes_no_pixel(rig):
    """Wrist renders skip the room below the table and the arm when they cannot be seen: the
    image equals a render with every group drawn, and no arm geom ever shows."""
    arm_bodies = {i for i in range(rig.model.nbody) if rig.model.body(i).name.startswith("ur5/")}
    arm_geoms = {g for g in range(rig.model.ngeom) if rig.model.geom_bodyid[g] in arm_bodies}
    for t in np.linspace(rig.t0_us, rig.duration_us, 12).astype(np.int64):
        np.testing.assert_array_equal(rig._render(int(t), "rgb"), rig._render(int(t), "rgb", all_groups=True))
        seg = rig._render(int(t), "seg", all_groups=True)
        assert not (set(np.unique(seg).tolist()) & arm_geoms)


def test_coarse_wrist_tessellation_changes_no_led_pixel(monkeypatch):
    """The wrist renderer draws cylinders with WRIST_NUMSTACKS stacks: the same LED pixels and
    (to rasterisation ties) the same image as MuJoCo's default tessellation."""
    import sim.envs.rig as rig_mod

    rigs = {}
    for stacks in (rig_mod.WRIST_NUMSTACKS, 16):
        monkeypatch.setattr(rig_mod, "WRIST_NUMSTACKS", stacks)
        rigs[stacks] = GraspRig(RigConfig.smoke(object_name="box_00"), seed=3)
    s = next(s for s in rigs[16].steps if s.leds == "good")
    for t in np.linspace(s.t_start_us + 1000, s.t_end_us - 1000, 12).astype(np.int64):
        a, b = (r.layers(int(t)) for r in rigs.values())
        assert (b.led_id >= 0).sum() > 0
        np.testing.assert_array_equal(a.led_id, b.led_id)
        assert np.count_nonzero(a.base != b.base) <= 5


def test_black_object_is_not_mistaken_for_an_unlit_led(monkeypatch):
    """An object coloured pure black still renders > 0 (colour floor), so only LEDs map to led_off."""
    import sim.envs.rig as rig_module
    from sim.envs.objects import get_object

    black = lambda *a, **k: dataclasses.replace(get_object(*a, **k), rgba=(0.0, 0.0, 0.0, 1.0))  # noqa: E731
    monkeypatch.setattr(rig_module, "get_object", black)
    r = GraspRig(RigConfig.smoke(object_name="box_01"), seed=0)
    g = mujoco.mj_name2id(r.model, mujoco.mjtObj.mjOBJ_GEOM, "object_geom")
    t = r.steps[2].t_start_us
    seg, img = r.render_segmentation(t), r.render_rgb(t)
    assert (seg == g).sum() > 100 and img[seg == g].reshape(-1, 3).sum(-1).min() > 0
    assert not np.any(r.intensity(t)[seg == g] == np.float32(r.config.led_off_luminance * r.config.dark_scale))


def test_arm_scene_compiles_and_holds_its_pose_without_warnings():
    """Menagerie-style model test: the arm's own scene steps 1 s from its home key without
    warnings, and the servos hold the pose."""
    from sim.envs.parts import ASSETS

    m = mujoco.MjModel.from_xml_path(str(ASSETS / "ur5" / "scene.xml"))
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    for _ in range(1000):
        mujoco.mj_step(m, d)
    assert all(w.number == 0 for w in d.warning)
    np.testing.assert_allclose(d.qpos, m.key_qpos[0], atol=2e-3)


def test_presets_accept_overrides():
    c = RigConfig.smoke(tilt_deg=7.0, object_name="mug_00")
    assert c.tilt_deg == 7.0 and c.motion_period_s == 0.5 and c.object_name == "mug_00"
    assert RigConfig.paper(gap_s=1.0) == dataclasses.replace(RigConfig(), gap_s=1.0)


def test_motion_too_fast_for_the_servos_warns():
    with pytest.warns(RuntimeWarning, match="cannot follow") as w:
        r = GraspRig(RigConfig.smoke(tilt_deg=30.0, yaw_deg=30.0), seed=0)
    assert "\n" not in str(w[0].message) and r.tracking_error_m > 0.02


def test_tracking_error_is_small_by_default(rig):
    assert rig.tracking_error_m < 0.01


def test_one_render_gives_the_rgb_and_the_depth_renders(rig):
    """mode "rgbd" reads colour and depth of one render: the same arrays as the separate RGB and depth
    renders (the LED light keys take their depth from it)."""
    for t in np.linspace(0, rig.duration_us - 1, 5).astype(np.int64):
        rgb, depth = rig._render(int(t), "rgbd")
        np.testing.assert_array_equal(rgb, rig._render(int(t), "rgb"))
        np.testing.assert_array_equal(depth, rig.render_depth(int(t)))


def test_real_light_layers_do_not_depend_on_where_the_light_key_depth_came_from():
    """A light key shaded from the depth of the layers' own render (t at the key instant) equals one
    shaded from a separate depth render (the key first asked for at another time)."""
    cfg = RigConfig.smoke(object_name="box_00", realism="real")
    a, b = GraspRig(cfg, seed=2), GraspRig(cfg, seed=2)
    s = a.steps[0]
    t_key = s.t_start_us + 2 * a.optics.light_dt_us
    b.layers(t_key - 1000)  # b shades the key t_key from render_depth
    la, lb = a.layers(t_key), b.layers(t_key)
    assert (s.leds, t_key) in a._light_keys and (s.leds, t_key) in b._light_keys
    np.testing.assert_array_equal(la.light, lb.light)
    np.testing.assert_array_equal(la.base, lb.base)


def test_textures_are_prefiltered_to_the_pixel_footprint_and_sampled_bilinearly():
    """With realism "real" the renderer gets the table tile and the object's print area-averaged to texels
    of one pixel footprint (the camera's distance / fx) and samples them without mipmaps (GL_LINEAR);
    the rest of the scene's textures keep MuJoCo's trilinear filtering."""
    from OpenGL import GL

    from sim.envs.parts import SceneObject, Table

    r = GraspRig(RigConfig.smoke(object_name="box_00", realism="real"), seed=0)
    fx, h = r.camera.K[0, 0], r.config.camera_height_m
    assert len(r.table.texture) == round(r.table.tile_m / (h / fx))
    top = r.obj.spec.mesh.bounds[1, 2]
    img = r.obj.texture[0]
    assert abs(img.shape[1] * (h - top) / fx - (r.obj.spec.mesh.bounds[1, 0] - r.obj.spec.mesh.bounds[0, 0])) < 0.01
    gl = r._get_renderer()
    gl._gl_context.make_current()
    filters = {}
    for name in (Table.TEXTURE, SceneObject.TEXTURE, "floor_grid"):
        tex = mujoco.mj_name2id(r.model, mujoco.mjtObj.mjOBJ_TEXTURE, name)
        GL.glBindTexture(GL.GL_TEXTURE_2D, int(gl._mjr_context.texture[tex]))
        filters[name] = GL.glGetTexParameteriv(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_MIN_FILTER)
    GL.glBindTexture(GL.GL_TEXTURE_2D, 0)
    assert filters == {Table.TEXTURE: GL.GL_LINEAR, SceneObject.TEXTURE: GL.GL_LINEAR,
                       "floor_grid": GL.GL_LINEAR_MIPMAP_LINEAR}


def test_camera_sized_wrist_buffer_renders_what_the_full_buffer_renders():
    """The wrist renderer's off-screen buffer is the camera's size: its frames equal mujoco.Renderer.render()
    on the model's full 640 x 480 buffer (built here the same way), and the model keeps its buffer size, so a
    larger figure still renders."""
    import sim.envs.rig as rig_mod
    from sim.envs.parts import SceneObject, Table, sample_bilinearly

    rig = GraspRig(RigConfig.smoke(object_name="hammer_00"), seed=1)  # the realistic default: textures, LED light
    g, q = rig.model.vis.global_, rig.model.vis.quality
    s = next(s for s in rig.steps if s.leds == "good")
    rig._render(s.t_start_us, "rgb")
    assert (g.offwidth, g.offheight) == (640, 480) and rig._get_renderer()._mjr_context.offWidth == rig.camera.width
    stacks, q.numstacks = q.numstacks, rig_mod.WRIST_NUMSTACKS
    ref = mujoco.Renderer(rig.model, height=rig.camera.height, width=rig.camera.width)
    q.numstacks = stacks
    sample_bilinearly(ref, (Table.TEXTURE, SceneObject.TEXTURE))
    for t in np.linspace(s.t_start_us + 1000, s.t_end_us - 1000, 6).astype(np.int64):
        img = rig._render(int(t), "rgb")
        ref.update_scene(rig.data, camera=rig.arm.cam_id, scene_option=rig._opt)
        np.testing.assert_array_equal(img, ref.render())
    ref.close()
    assert rig.render_outside(s.t_start_us, width=320, height=240).shape == (240, 320, 3)
