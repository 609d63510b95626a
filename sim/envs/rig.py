"""The digital twin of the grasping rig (Section II): arm + wrist DAVIS, table, object,
four blinking LED markers, the four-step recording protocol, and exact ground truth.

Composition (mujoco.MjSpec), part by part (sim.envs.parts, sim.envs.leds): the table
(``sim/assets/scene.xml``: room, table, lights), the arm (``sim/assets/ur5/ur5.xml``) attached
at a mount frame, the LED board (eight LED discs: the good and the bad grasp's corners) and the
object (:func:`sim.envs.objects.add_object`).

The whole episode is simulated once at construction (camera trajectory -> pinocchio IK ->
MuJoCo position servos, 1 ms physics), storing qpos at every physics step.  Every query
(`layers`, `intensity`, `ground_truth`, ...) interpolates the stored qpos and runs
kinematics only, so queries can come in any order.  The rig implements the recorder's
named interface, evgrasp.scene.RecordableScene.

Times are integer microseconds since the start of the first step; pixels follow
:mod:`evgrasp.camera` (OpenCV).  See docs/scene.md.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import time
import warnings

import numpy as np

import sim  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
import mujoco

from evgrasp.camera import DAVIS240, CameraModel, project
from evgrasp.markers import DEFAULT_PERIODS_US, check_periods, led_on, led_switch_times_us
from evgrasp.scene import Flicker, Layers, SceneFacts
from evgrasp.seeding import identity_seed
from evgrasp.timebase import Step, motion_phase
from sim.envs import motion
from sim.envs.grasps import N_BAD, N_GOOD, GraspParams, corners_in_world, grasp_candidates
from sim.envs.leds import (LED_GROUP, LedBoard, LedOptics, light_layer, light_support, psf_kernel, shade_led_light,
                           srgb_to_linear)
from sim.envs.looks import SceneLook, choose_table_texture, object_texture, resample_texture, texels_for
from sim.envs.objects import get_object, resolve_objects
from sim.envs.parts import Q_SEED, Arm, SceneObject, Table, sample_bilinearly

__all__ = ["RigConfig", "GraspRig", "widen_grasps", "STEP_NAMES", "REALISM_LEVELS"]

STEP_NAMES = ("led_good", "led_bad", "object_dark", "object_bright")  # Section II-B, Fig. 3
# "clean": the v0.2 world (no LED light on surfaces, no optics, no flicker, no texture, exactly repeating motion);
# "real": every modelled phenomenon on.  Each phenomenon group is a frozen dataclass field of RigConfig whose
# ``off()`` is its clean setting; the rig uses ``group if realism == "real" else group.off()``.
REALISM_LEVELS = ("clean", "real")
WRIST_NUMSTACKS = 2  # tessellation of the wrist camera's primitives (see GraspRig._get_renderer)
MAX_TRACKING_ERROR_M = 0.02  # camera position error allowed (default motion: ~1 mm, smoke: ~6 mm)


@dataclasses.dataclass(frozen=True)
class RigConfig:
    """Parameters of one episode of the rig.  Units in the names; presets below."""

    object_name: str = "box_00"
    mesh_dir: str | None = None           # folder of the user's own OBJ/STL meshes
    object_seed: int = 0                  # library seed: same name + object_seed = same object
    camera: CameraModel = DAVIS240
    led_periods_us: tuple = DEFAULT_PERIODS_US  # Section III-A
    led_radius_m: float = 0.0025          # 5 mm LED
    led_height_m: float = 0.002           # LED disc top 2 mm above the table
    led_clearance_m: float = 0.008        # rectangles (and LEDs) widened past the contacts: open-plate footprint
    led_min_visible: float = 0.9          # a layout is eligible when the camera sees each of its LEDs this share
                                          # of a motion period (issue 18); 0: placed without regard to occlusion
    led_on_intensity: float = 3.0         # lit LED, linear units: ~4x a white surface in bright light
    led_off_luminance: float = 0.01       # unlit LED lens (reflectance-like, scales with the lighting)
    bright_scale: float = 1.0             # scene radiance scale, bright room
    dark_scale: float = 0.04              # dim room: 25x fewer photons (~ 500 lux -> 20 lux)
    led_lighting: str = "bright"          # lighting of the two LED steps
    motion_period_s: float = 2.0          # period of the rotating/tilting motion
    camera_height_m: float = 0.32         # camera-to-pivot distance (pivot: footprint centre on the table)
    tilt_deg: float = 12.0                # cone half-angle of the optical axis about the vertical
    yaw_deg: float = 12.0                 # roll amplitude about the optical axis
    periods_per_step: int = 2             # Section II-B: each step lasts >= 2 periods
    gap_s: float = 0.5                    # connection gap between steps (Fig. 3)
    settle_s: float = 1.0                 # simulated before t = 0 (servo transients, object settling)
    timestep_s: float = 0.001             # physics step
    ik_samples_per_period: int = 200
    grasp_params: GraspParams = GraspParams()
    n_good_grasps: int = N_GOOD           # labelled good grasps (multi-grasp ground truth); spread rule may give fewer
    n_bad_grasps: int = N_BAD
    realism: str = "real"                 # REALISM_LEVELS ("clean": the v0.2 world)
    motion_noise: motion.MotionNoise = motion.MotionNoise()  # period jitter, wrist error, vibration ("real" only)
    led_optics: LedOptics = LedOptics()   # LED light, lens PSF, LED spread, room flicker (used when realism="real")
    look: SceneLook = SceneLook()         # table texture, object colour regions and prints (sim.envs.looks)
    # The steps recorded, in protocol order: all four by default; detector data labelled from the ground
    # truth needs only the object-only steps (RigConfig.detector()).
    protocol_steps: tuple = STEP_NAMES

    def __post_init__(self):
        if self.realism not in REALISM_LEVELS:
            raise ValueError(f"realism must be one of {', '.join(REALISM_LEVELS)}, got {self.realism!r}")
        if not isinstance(self.camera, CameraModel):
            raise ValueError(f"camera must be an evgrasp.camera.CameraModel, got {type(self.camera).__name__}")
        periods = check_periods(self.led_periods_us)
        if len(periods) != 4:
            raise ValueError(f"the rig has four LEDs; give four led_periods_us, got {self.led_periods_us}")
        object.__setattr__(self, "led_periods_us", periods)
        if self.mesh_dir is not None:
            object.__setattr__(self, "mesh_dir", str(self.mesh_dir))
        resolve_objects([self.object_name], mesh_dir=self.mesh_dir)  # unknown name / bad folder -> ValueError
        if self.led_lighting not in ("bright", "dark"):
            raise ValueError(f"led_lighting must be 'bright' or 'dark', got {self.led_lighting!r}")
        for f in ("led_radius_m", "led_height_m", "led_on_intensity", "led_off_luminance", "bright_scale",
                  "dark_scale", "motion_period_s", "camera_height_m", "timestep_s"):
            if not 0 < getattr(self, f) < float("inf"):
                raise ValueError(f"{f} must be a positive finite number, got {getattr(self, f)}")
        if not (0 <= self.tilt_deg < 45 and 0 <= self.yaw_deg < 90):
            raise ValueError(f"tilt_deg must be in [0, 45) and yaw_deg in [0, 90), got {self.tilt_deg}, {self.yaw_deg}")
        if self.led_clearance_m < 0:
            raise ValueError(f"led_clearance_m must be >= 0, got {self.led_clearance_m}")
        if not 0 <= self.led_min_visible <= 1:
            raise ValueError(f"led_min_visible is a share of the motion period, in [0, 1], got {self.led_min_visible}")
        if self.gap_s < 0 or self.settle_s < 0:
            raise ValueError(f"gap_s and settle_s must be >= 0, got {self.gap_s}, {self.settle_s}")
        dt_us = self.timestep_s * 1e6
        if abs(dt_us - round(dt_us)) > 1e-6 or self.timestep_s > 0.002:
            raise ValueError(f"timestep_s must be a whole number of microseconds <= 2 ms, got {self.timestep_s}")
        if not isinstance(self.grasp_params, GraspParams):
            raise ValueError("grasp_params must be a sim.envs.grasps.GraspParams")
        for f in ("n_good_grasps", "n_bad_grasps"):
            if int(getattr(self, f)) != getattr(self, f) or getattr(self, f) < 1:
                raise ValueError(f"{f} must be an integer >= 1 (the rig shows one good and one bad grasp), "
                                 f"got {getattr(self, f)}")
        if int(self.ik_samples_per_period) < 16:
            raise ValueError(f"ik_samples_per_period must be >= 16, got {self.ik_samples_per_period}")
        if not isinstance(self.motion_noise, motion.MotionNoise):
            raise ValueError("motion_noise must be a sim.envs.motion.MotionNoise")
        if not isinstance(self.led_optics, LedOptics):
            raise ValueError("led_optics must be a sim.envs.leds.LedOptics")
        if not isinstance(self.look, SceneLook):
            raise ValueError("look must be a sim.envs.looks.SceneLook")
        steps = tuple(self.protocol_steps)
        if not steps or len(set(steps)) != len(steps) or list(steps) != [n for n in STEP_NAMES if n in steps]:
            raise ValueError(f"protocol_steps must be distinct names of {', '.join(STEP_NAMES)} in that order, "
                             f"got {self.protocol_steps}")
        object.__setattr__(self, "protocol_steps", steps)
        # Section II-B: each step lasts >= 2 periods, which the synchronisation of the LED steps (eq. 1) needs;
        # an object-only protocol labelled from ground truth (the detector preset) may record one period per lighting.
        least = 2 if any(n.startswith("led_") for n in steps) else 1
        if int(self.periods_per_step) != self.periods_per_step or self.periods_per_step < least:
            why = " when the protocol has LED steps (Section II-B, eq. 1)" if least == 2 else ""
            raise ValueError(f"periods_per_step must be an integer >= {least}{why}, got {self.periods_per_step}")

    @property
    def duration_us(self) -> int:
        """Episode length: the recorded steps and the gaps between them (the settle phase is before t = 0)."""
        step_us = int(self.periods_per_step) * int(round(self.motion_period_s * 1e6))
        n = len(self.protocol_steps)
        return n * step_us + (n - 1) * int(round(self.gap_s * 1e6))

    @classmethod
    def smoke(cls, **kw) -> "RigConfig":
        """Short episode: 0.5 s motion period, small amplitude (image motion << 1 px/ms)."""
        preset = dict(motion_period_s=0.5, tilt_deg=5.0, yaw_deg=5.0, gap_s=0.2, settle_s=0.5)
        return dataclasses.replace(cls(), **{**preset, **kw})

    @classmethod
    def fast(cls, **kw) -> "RigConfig":
        """Fast motion for stressing the trackers: a 0.4 s period, mostly roll (80 deg about the optical
        axis, 5 deg tilt) with the camera 0.25 m above the pivot, LED images at up to 1.4-2.8 px/ms
        depending on the object (beyond Section III-C's 1 px/ms), eight periods per step.  The servos
        follow within the UR5's torques with the inverse-dynamics feed-forward
        (MotionNoise.model_feedforward); the wrist turns faster than a UR5's rated joint speed
        (docs/scene.md)."""
        preset = dict(motion_period_s=0.4, tilt_deg=5.0, yaw_deg=80.0, camera_height_m=0.25, periods_per_step=8,
                      motion_noise=dataclasses.replace(cls().motion_noise, model_feedforward=True))
        return dataclasses.replace(cls(), **{**preset, **kw})

    @classmethod
    def detector(cls, **kw) -> "RigConfig":
        """Detector data labelled from the ground truth: only the object-only steps (dark, then bright)."""
        return dataclasses.replace(cls(), **{"protocol_steps": ("object_dark", "object_bright"), **kw})

    @classmethod
    def paper(cls, **kw) -> "RigConfig":
        """The paper's protocol: the default (2 s period, two periods per step)."""
        return dataclasses.replace(cls(), **kw)


class GraspRig:
    """One episode of the rig, composed of its parts (``table``, ``arm``, ``leds``, ``obj``).
    See the module docstring and docs/architecture.md."""

    def __init__(self, config: RigConfig | None = None, seed: int = 0):
        self.config = cfg = config if config is not None else RigConfig()
        self.seed = int(seed)
        self.camera: CameraModel = cfg.camera
        ss = np.random.SeedSequence(self.seed)
        rng_grasp, rng_choice, rng_led, self._rng_jitter, self._rng_wrist = (np.random.default_rng(s)
                                                                             for s in ss.spawn(5))
        self.motion_noise = cfg.motion_noise if cfg.realism == "real" else cfg.motion_noise.off()
        # LED optics (issue 17): the clean world uses their off() setting; the draws are the episode's
        # LED spread and flicker phase, and the object's finish (from its identity alone).
        self.optics = cfg.led_optics if cfg.realism == "real" else cfg.led_optics.off()
        self.optics_draw = self.optics.draw(np.random.default_rng(ss.spawn(1)[0]),
                                            np.random.default_rng(identity_seed("finish", cfg.object_name,
                                                                                int(cfg.object_seed))))
        self.flicker = (Flicker(self.optics.flicker_hz, self.optics.flicker_depth, self.optics_draw["flicker_phase_us"])
                        if self.optics.flicker_depth > 0 else None)
        self._light_keys: dict = {}
        o = self.optics
        self._psf = psf_kernel(o.psf_sigma_px, o.halo_share, o.halo_sigma_px)  # (1, 1) ones when the PSF is off

        # --- parts; the table's texture is drawn per episode, an object's print belongs to the object
        look = cfg.look if cfg.realism == "real" else cfg.look.off()
        self.table_texture, tex = choose_table_texture(look, np.random.default_rng(identity_seed(self.seed, "table")))
        self.table = Table(tex, look.table_tile_m, cfg.camera_height_m / cfg.camera.K[0, 0])  # pixel footprint
        self.arm = Arm(cfg.camera)
        self.leds = LedBoard(cfg.led_radius_m, cfg.led_height_m, cfg.led_on_intensity, cfg.led_off_luminance,
                             self.optics.on_gain * self.optics_draw["led_gain"] if self.optics.active else None)
        obj = get_object(cfg.object_name, seed=cfg.object_seed, mesh_dir=cfg.mesh_dir)
        obj_tex = object_texture(obj, np.random.default_rng(identity_seed(cfg.object_seed, cfg.object_name, "look")),
                                 look)
        if obj_tex is not None:  # pre-filtered to the pixel footprint on its top (sample_bilinearly)
            top_m = max(cfg.camera_height_m - float(obj.mesh.bounds[1, 2]), 0.01) / cfg.camera.K[0, 0]
            obj_tex = (resample_texture(obj_tex[0], *texels_for(look.object_texel_m, obj_tex[0].shape, top_m)),
                       obj_tex[1])
        self.obj = SceneObject(obj, texture=obj_tex)
        self.object = self.obj.spec
        self.pivot = self.obj.footprint_centre

        # --- grasps, and the LED layouts' candidates
        cand = grasp_candidates(self.object, rng_grasp, cfg.grasp_params, int(cfg.n_good_grasps),
                                int(cfg.n_bad_grasps))
        self.grasps_world = corners_in_world(widen_grasps(cand.corners, cfg.led_clearance_m), self.obj.pos_m)
        self.grasps_world[..., 2] = 0.0
        self.grasps_good = np.asarray(cand.good, dtype=bool)
        self.grasps_reason = tuple(cand.reason)
        gi, bi = np.flatnonzero(self.grasps_good), np.flatnonzero(~self.grasps_good)
        if len(gi) == 0 or len(bi) == 0:
            raise ValueError(f"object {cfg.object_name!r} has no {'good' if len(gi) == 0 else 'bad'} grasp "
                             "candidate; choose another object")
        self._choice = (rng_choice, gi, bi)
        self._led_candidates = self.leds.candidates(self.grasps_world)

        # --- LEDs
        self.led_periods_us = np.array(cfg.led_periods_us, dtype=np.int64)
        self.led_phase_us = np.array([rng_led.integers(0, p) for p in cfg.led_periods_us], dtype=np.int64)

        # --- protocol (Section II-B, Fig. 3); t = 0 is the start of the first step
        self.motion_period_us = int(round(cfg.motion_period_s * 1e6))
        step_us = int(cfg.periods_per_step) * self.motion_period_us
        gap_us = int(round(cfg.gap_s * 1e6))
        lights = (cfg.led_lighting, cfg.led_lighting, "dark", "bright")
        leds = ("good", "bad", None, None)
        kept = [i for i, n in enumerate(STEP_NAMES) if n in cfg.protocol_steps]
        self.steps = tuple(Step(STEP_NAMES[i], k * (step_us + gap_us), k * (step_us + gap_us) + step_us, lights[i],
                                leds[i]) for k, i in enumerate(kept))
        self.duration_us = self.steps[-1].t_end_us

        W, H = self.camera.width, self.camera.height  # camera-frame rays through the image corners
        uv1 = np.array([[-0.5, -0.5, 1], [W - 0.5, -0.5, 1], [-0.5, H - 0.5, 1], [W - 0.5, H - 0.5, 1]])
        self._corner_rays = np.linalg.solve(self.camera.K, uv1.T).T

        # --- model
        self._build_model()
        self._simulate()
        self._place_leds()
        self._renderer = None

    @property
    def led_world(self) -> dict:
        """{"good": (4, 3), "bad": (4, 3)} LED top-face centres, metres, LED order."""
        return self.leds.world

    # ------------------------------------------------------------------ building
    def _build_model(self):
        """Compose the parts into one MjSpec (this order fixes every id), compile, bind."""
        spec = self.table.spec(self.config.timestep_s, self.camera)
        self.arm.add_to(spec)
        gi, bi = self._choice[1:]  # placeholder layouts; _place_leds moves them after the simulation
        self.leds.add_to(spec, {"good": self._led_candidates[gi[0]], "bad": self._led_candidates[bi[0]]})
        self.obj.add_to(spec)
        self.model = m = spec.compile()
        self.data = mujoco.MjData(m)
        self.table.bind(m)
        self.leds.bind(m)
        self.obj.bind(m)
        self.arm.bind(m, self.data)

    def _simulate(self):
        """Camera trajectory -> IK (one period) -> servo references -> physics over the episode."""
        cfg, m, d, arm = self.config, self.model, self.data, self.arm
        tic = time.perf_counter()
        self.ik = ik = arm.ik()
        n = int(cfg.ik_samples_per_period)
        T = cfg.motion_period_s
        poses = self._nominal_pose(np.arange(n) * (T / n))
        q_start, err = ik.solve(poses[0], Q_SEED)
        if err > 1e-7:
            raise ValueError(f"camera pose out of the arm's reach (IK residual {err:.2g}): "
                             "lower camera_height_m or the tilt/yaw amplitudes")
        self.q_ref, _ = motion.periodic_joint_trajectory(ik, poses, T, q_start)
        dq_ref = self.q_ref.derivative()

        dt_us = int(round(cfg.timestep_s * 1e6))
        self.dt_us = dt_us
        self.t0_us = -int(math.ceil(cfg.settle_s * 1e6 / dt_us)) * dt_us
        n_steps = (self.duration_us - self.t0_us) // dt_us + 1
        t_s = (self.t0_us + np.arange(n_steps) * dt_us) * 1e-6
        noise = self.motion_noise
        self.motion_period_starts_us = motion.period_starts_us(self.t0_us, self.duration_us, self.motion_period_us,
                                                               noise.period_jitter_us, self._rng_jitter)
        if noise.period_jitter_us > 0:  # each period runs at its own pace (MotionNoise)
            ph_us, rate = motion_phase(self.t0_us + np.arange(n_steps) * dt_us,
                                              self.motion_period_starts_us, self.motion_period_us)
            ph = ph_us * 1e-6
        else:
            ph, rate = np.mod(t_s, T), 1.0
        if noise.model_feedforward:
            ddq_ref = self.q_ref.derivative(2)
            ctrl = arm.servo_command_dynamics(m, self.q_ref(ph), dq_ref(ph) * np.reshape(rate, (-1, 1)),
                                              ddq_ref(ph) * np.reshape(rate, (-1, 1)) ** 2)
        else:
            ctrl = arm.servo_command(m, self.q_ref(ph), dq_ref(ph) * np.reshape(rate, (-1, 1)))

        mujoco.mj_resetData(m, d)
        d.qpos[arm.qadr] = self.q_ref(ph[0])
        d.qvel[arm.dof] = dq_ref(ph[0]) * np.reshape(rate, -1)[0]
        d.time = t_s[0]
        qpos = np.empty((n_steps, m.nq))
        qpos[0] = d.qpos
        tic_phys = time.perf_counter()
        for i in range(1, n_steps):
            d.ctrl[arm.act] = ctrl[i - 1]
            mujoco.mj_step(m, d)
            qpos[i] = d.qpos
        if noise.has_wrist_noise:
            # Servo tracking error and vibration at the wrist, as joint offsets of the simulated arm (the
            # rigid model has no structural modes, and its servos would filter a commanded vibration); the
            # arm touches nothing, so the object's physics is unchanged, and every query sees the errors.
            dx = motion.wrist_noise(n_steps, cfg.timestep_s, noise, self._rng_wrist)
            qpos[:, arm.qadr] += motion.wrist_noise_joints(ik, self.q_ref, T, ph, dx, n)
        self.qpos = qpos
        self.timing = {"ik_s": tic_phys - tic, "physics_s": time.perf_counter() - tic_phys,
                       "physics_steps": n_steps - 1}
        self.warnings = {mujoco.mjtWarning(i).name: int(d.warning[i].number) for i in range(len(d.warning))
                         if d.warning[i].number}
        if self.warnings:
            raise RuntimeError(f"MuJoCo warnings during the episode: {self.warnings}")
        # The servos should follow the command; a motion too fast for them still gives a consistent
        # episode (the ground truth is the simulated pose), but not the requested motion: warn.
        ts = np.arange(0, self.duration_us + 1, 10 * dt_us)
        got = np.array([(self._set_time(int(x)), self._cam_pose()[:3, 3])[1] for x in ts])
        err = float(np.linalg.norm(got - self.desired_camera_pose(ts * 1e-6)[:, :3, 3], axis=1).max())
        self.tracking_error_m = err
        if err > MAX_TRACKING_ERROR_M:
            warnings.warn(f"the arm cannot follow the camera trajectory (tracking error {1e3 * err:.0f} mm > "
                          f"{1e3 * MAX_TRACKING_ERROR_M:.0f} mm): lengthen motion_period_s or lower tilt_deg / yaw_deg",
                          RuntimeWarning, stacklevel=3)
        z = qpos[:, self.obj.qadr + 2]
        if z.min() < -0.01 or np.abs(qpos[-1, self.obj.qadr:self.obj.qadr + 2]).max() > 0.05:
            raise RuntimeError(f"object {self.config.object_name!r} did not stay on the table")

    def _place_leds(self, n_times: int = 40):
        """Put the LED layouts where an experimenter would (LedBoard.choose): each LED of a layout seen
        by the camera at least ``led_min_visible`` of a motion period (:meth:`point_visibility` at
        ``n_times`` instants), else the layout whose least-seen LED is seen most.  LEDs have no
        physics, so they are placed after the simulation.  ``led_visibility`` records the share of the
        period each placed LED is seen."""
        rng, gi, bi = self._choice
        times = np.arange(n_times) * (self.motion_period_us // n_times)
        seen = self.point_visibility(self._led_candidates.reshape(-1, 3) - [0.0, 0.0, 1e-4], times).reshape(-1, 4)
        self.candidate_visibility = seen  # (G, 4) share of the instants each candidate's LEDs are seen
        self.grasp_index = self.leds.choose(seen, gi, bi, rng, self.config.led_min_visible)
        self.led_visibility = {k: seen[i].copy() for k, i in self.grasp_index.items()}  # {"good": (4,), "bad": (4,)}
        self.leds.place(self.model, {k: self._led_candidates[i] for k, i in self.grasp_index.items()})
        # Fastest image motion of the LEDs over one period (steady state, 1 ms grid), px/ms;
        # Section III-C wants < 1 (the default gives ~0.2).
        t = np.arange(0, min(self.motion_period_us, self.duration_us) + 1, 1000)
        uv = self.project_world(np.concatenate(list(self.led_world.values())), t)
        self.led_speed_px_per_ms = float(np.nanmax(np.linalg.norm(np.diff(uv, axis=0), axis=-1)))

    def point_visibility(self, points_world: np.ndarray, t_us) -> np.ndarray:
        """Share of the times (T,) at which each world point (N, 3) is inside the image and not hidden
        (a ray from the optical centre reaches it before any scene geom; LEDs not drawn): (N,)."""
        pts = np.asarray(points_world, dtype=np.float64)
        W, H, K = self.camera.width, self.camera.height, self.camera.K
        group = np.array([1, 1, 1, 0, 0, 0], dtype=np.uint8)
        seen = np.zeros(len(pts))
        gid = np.zeros(1, dtype=np.int32)
        times = np.atleast_1d(np.asarray(t_us, dtype=np.int64))
        for t in times:
            self._set_time(int(t))
            P = self._cam_pose()
            uv, z = project(pts, P, K)
            inside = (z > 0) & (uv[:, 0] >= -0.5) & (uv[:, 0] <= W - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] <= H - 0.5)
            for j in np.flatnonzero(inside):
                x = mujoco.mj_ray(self.model, self.data, P[:3, 3], pts[j] - P[:3, 3], group, 1, self.arm.cam_body, gid)
                seen[j] += x < 0 or x >= 1.0 - 1e-9
        return seen / len(times)

    # ------------------------------------------------------------------ motion
    def desired_camera_pose(self, t_s) -> np.ndarray:
        """(T,) seconds -> (T, 4, 4) commanded world-from-camera (OpenCV axes), at the motion's own
        pace (its jittered periods, :meth:`motion_phase_us`), without the wrist's errors."""
        if self.motion_noise.period_jitter_us > 0:
            t_s = self.motion_phase_us(np.asarray(t_s, dtype=np.float64) * 1e6) * 1e-6
        return self._nominal_pose(t_s)

    def _nominal_pose(self, t_s) -> np.ndarray:
        """The exactly periodic commanded motion (motion.camera_poses) at times / phase times t_s (s)."""
        c = self.config
        return motion.camera_poses(t_s, self.pivot, c.camera_height_m, c.tilt_deg, c.yaw_deg,
                                   c.motion_period_s)

    def motion_phase_us(self, t_us) -> np.ndarray:
        """Ground-truth phase of the periodic motion at t (T,): µs into the nominal period, [0, T),
        the instant of the commanded motion the arm is at (evgrasp.tracking.sync.true_phase_us)."""
        return motion_phase(t_us, self.motion_period_starts_us, self.motion_period_us)[0]

    def _set_time(self, t_us: int):
        """Interpolate the stored qpos at t and run kinematics (no dynamics)."""
        t = int(t_us)
        if not self.t0_us <= t <= self.duration_us:
            raise ValueError(f"t_us={t} outside the simulated span [{self.t0_us}, {self.duration_us}] us")
        i, r = divmod(t - self.t0_us, self.dt_us)
        q = self.qpos[i]
        if r:
            w = r / self.dt_us
            q = (1 - w) * q + w * self.qpos[i + 1]
            a = self.obj.qadr + 3
            q[a:a + 4] /= np.linalg.norm(q[a:a + 4])
        d = self.data
        d.qpos[:] = q
        mujoco.mj_kinematics(self.model, d)
        mujoco.mj_camlight(self.model, d)

    def _sees_below_table(self) -> bool:
        """Whether any pixel's ray misses the table top (then the floor and legs must be drawn):
        groups 1 (room) and 2 (arm, behind the camera) cost ~60 % of a wrist render."""
        return not self.table.covers_view(self._cam_pose(), self._corner_rays)

    def _cam_pose(self) -> np.ndarray:
        return self.arm.camera_pose(self.data)

    # ------------------------------------------------------------------ protocol
    def step_at(self, t_us: int) -> Step | None:
        for s in self.steps:
            if s.t_start_us <= t_us < s.t_end_us:
                return s
        return None

    def lighting_at(self, t_us: int) -> str:
        """A step's lighting holds from the middle of the gap before it to the middle of the gap after."""
        for s, nxt in zip(self.steps[:-1], self.steps[1:]):
            if t_us < (s.t_end_us + nxt.t_start_us) / 2:
                return s.lighting
        return self.steps[-1].lighting

    def scale_at(self, t_us: int) -> float:
        c = self.config
        return c.bright_scale if self.lighting_at(t_us) == "bright" else c.dark_scale

    def led_state(self, t_us) -> np.ndarray:
        """(4,) bool (or (T, 4) for (T,) times): which LEDs are lit; all False outside LED steps."""
        t = np.asarray(t_us, dtype=np.int64)
        on = led_on(t[..., None], self.led_periods_us, self.led_phase_us)
        in_led = np.zeros(t.shape, dtype=bool)
        for s in self.steps:
            if s.leds is not None:
                in_led |= (t >= s.t_start_us) & (t < s.t_end_us)
        return on & in_led[..., None]

    def led_switch_times_us(self, t0_us: int, t1_us: int) -> np.ndarray:
        """Sorted instants t in [t0_us, t1_us) where the lit-LED state changes, led_state(t) != led_state(t - 1):
        blink edges (evgrasp.markers.led_switch_times_us) inside LED steps and the LED steps' bounds."""
        t0, t1 = int(t0_us), int(t1_us)
        cand = [np.zeros(0, dtype=np.int64)]
        for s in self.steps:
            a, b = max(t0, s.t_start_us), min(t1, s.t_end_us + 1)
            if s.leds is None or a >= b:
                continue
            cand.append(np.array([s.t_start_us, s.t_end_us], dtype=np.int64))
            cand += [led_switch_times_us(a, b, p, ph) for p, ph in zip(self.led_periods_us, self.led_phase_us)]
        t = np.unique(np.concatenate(cand))
        t = t[(t >= t0) & (t < t1)]
        return t[np.any(self.led_state(t - 1) != self.led_state(t), axis=-1)]

    # ------------------------------------------------------------------ rendering
    def _get_renderer(self):
        if self._renderer is None:
            # The LEDs are the only primitives the wrist camera sees: cylinders need no stacks along their
            # axis, and 16 of them cost ~0.4 ms per frame in llvmpipe for identical images (tested).  Its
            # off-screen buffer is the camera's size, not the model's (640 x 480, for figures): llvmpipe takes
            # 8-13 % less CPU per frame in it, for identical images (tested; docs/benchmarks.md).
            q, g = self.model.vis.quality, self.model.vis.global_
            stacks, q.numstacks = q.numstacks, WRIST_NUMSTACKS
            size = g.offwidth, g.offheight
            g.offwidth, g.offheight = self.camera.width, self.camera.height
            try:
                self._renderer = mujoco.Renderer(self.model, height=self.camera.height, width=self.camera.width)
            except Exception as e:  # noqa: BLE001 - every GL failure has the same fix
                raise RuntimeError(
                    f"cannot create an off-screen OpenGL context (MUJOCO_GL={os.environ.get('MUJOCO_GL')}: "
                    f"{type(e).__name__}: {e}); set MUJOCO_GL=egl or osmesa before mujoco is first imported "
                    "and install libegl1 / libosmesa6"
                ) from None
            finally:
                q.numstacks = stacks
                g.offwidth, g.offheight = size
            sample_bilinearly(self._renderer, (Table.TEXTURE, SceneObject.TEXTURE))
            self._opt = mujoco.MjvOption()
        return self._renderer

    def _render(self, t_us: int, mode: str, led_state=None, active=True, all_groups=False):
        """Render from the wrist camera.  mode: rgb | depth | seg | rgbd (the rgb and the depth of one
        render: a tuple).  led_state None -> all lit.
        all_groups: draw the room and the arm even where they cannot be seen (reference for tests)."""
        r = self._get_renderer()
        self._set_time(t_us)
        step = self.step_at(t_us)
        which = step.leds if (step is not None and active) else None
        opt = self._opt
        opt.geomgroup[:] = [1, 1, 1, 0, 0, 0] if all_groups else [1, int(self._sees_below_table()), 0, 0, 0, 0]
        if which is not None:
            opt.geomgroup[LED_GROUP[which]] = 1
        opt.sitegroup[:] = 0
        self.leds.show(self.model, np.ones(4, dtype=bool) if led_state is None else led_state)
        if mode in ("rgb", "rgbd"):
            r.update_scene(self.data, camera=self.arm.cam_id, scene_option=opt)
            return _read_pixels(r, depth=mode == "rgbd")
        if mode == "depth":
            r.enable_depth_rendering()
        elif mode == "seg":
            r.enable_segmentation_rendering()
        try:
            r.update_scene(self.data, camera=self.arm.cam_id, scene_option=opt)
            img = r.render()
        finally:
            r.disable_depth_rendering()
            r.disable_segmentation_rendering()
        if mode == "seg":  # (H, W) geom id, -1 where no geom
            seg = np.where(img[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), img[..., 0], -1).astype(np.int32)
            return seg
        return img.copy()

    def layers(self, t_us: int) -> Layers:
        """One RGB render with every LED of the active step lit in its own colour -> Layers; with the LED
        optics on (realism "real"), plus the light layer: each LED's lens-blurred image and its light on
        the surfaces around it (docs/scene.md, "LED optics")."""
        t_us = int(t_us)
        o = self.optics
        step = self.step_at(t_us)
        depth = None
        if (o.active and o.intensity_mcd > 0 and step is not None and step.leds is not None
                and self._key_time(step, t_us) == t_us and (step.leds, t_us) not in self._light_keys):
            rgb, depth = self._render(t_us, "rgbd")  # a light key's instant: its depth from the same render
        else:
            rgb = self._render(t_us, "rgb")
        lay = self.leds.layers(rgb, self.scale_at(t_us))
        if not o.active:
            return lay
        if step is None or step.leds is None:
            return dataclasses.replace(lay, light=np.zeros((4,) + lay.base.shape, np.float32))
        amp = lay.led_on - lay.led_off
        shift = np.zeros((4, 2), dtype=np.int64)
        gain = spec = np.zeros((4, 1, 1), np.float32)
        support = np.zeros((4, 4), np.int64)
        if o.intensity_mcd > 0:
            uv = project(self.led_world[step.leds], self._cam_pose(), self.camera.K)[0]  # before the key's render
            gain, spec, support, uv_key = self._light_key(step, t_us, depth)
            d = np.round(uv - uv_key)  # the light moves with its LED (a NaN position: not moved)
            shift = np.where(np.isnan(d), 0.0, d).astype(np.int64)
        light = light_layer(lay.led_id, amp, self._psf, lay.base, gain, spec, support, shift)
        return dataclasses.replace(lay, light=light)

    def _key_time(self, step: Step, t_us: int) -> int:
        """The light key instant nearest t in an LED step: every ``light_dt_us`` from the step's start."""
        dt = int(self.optics.light_dt_us)
        return min(step.t_start_us + int(round((t_us - step.t_start_us) / dt)) * dt, step.t_end_us - 1)

    def _light_key(self, step: Step, t_us: int, depth=None):
        """The LEDs' light on the surfaces at the key instant nearest t (every ``light_dt_us`` from the
        step's start): shading of a depth render (sim.envs.leds.shade_led_light; ``depth``: the depth render
        at t, used when t is the key instant).  Returns (gain (4, H, W), spec (4, H, W), their support
        boxes (4, 4), LED pixels at the key (4, 2)); the last few keys are cached."""
        o = self.optics
        t_key = self._key_time(step, t_us)
        if (step.leds, t_key) in self._light_keys:
            return self._light_keys[(step.leds, t_key)]
        if depth is None or t_us != t_key:
            depth = self.render_depth(t_key)
        else:
            self._set_time(t_key)
        P = self._cam_pose()
        led = self.led_world[step.leds]
        m = self.model
        amb = float(m.vis.headlight.ambient[0])
        dif = float(m.light_diffuse[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_LIGHT, "top"), 0])
        white = float(srgb_to_linear(amb + dif))
        room = o.room_lux * self.scale_at(t_key) / self.config.bright_scale
        e0 = room * float(srgb_to_linear(amb)) / white  # vertical faces: the headlight's ambient alone
        d = self.optics_draw
        gain, spec = shade_led_light(depth, self.camera.K, P, led + [0.0, 0.0, 5e-4],
                                     1e-3 * o.intensity_mcd * d["led_gain"], self.leds.radius_m, self.leds.height_m,
                                     (e0, room - e0), white * self.config.bright_scale / o.room_lux,
                                     d["specular"], d["shininess"])
        key = (gain, spec, light_support(gain, spec), project(led, P, self.camera.K)[0])
        if len(self._light_keys) >= 3:
            self._light_keys.pop(next(iter(self._light_keys)))
        self._light_keys[(step.leds, t_key)] = key
        return key

    def intensity(self, t_us: int, led_state=None) -> np.ndarray:
        """Brute-force render with the LEDs in `led_state` (default: the blink law at t) -> (H, W) float32."""
        t_us = int(t_us)
        state = self.led_state(t_us) if led_state is None else np.asarray(led_state, dtype=bool)
        return self.leds.intensity(self._render(t_us, "rgb", led_state=state), self.scale_at(t_us))

    def render_rgb(self, t_us: int, led_state=None) -> np.ndarray:
        """(H, W, 3) uint8 wrist-camera view (LEDs in `led_state`, default the blink law at t)."""
        state = self.led_state(int(t_us)) if led_state is None else led_state
        return self._render(int(t_us), "rgb", led_state=state)

    def render_depth(self, t_us: int) -> np.ndarray:
        """(H, W) float32 depth along the optical axis, metres (LEDs of the active step shown)."""
        return self._render(int(t_us), "depth")

    def render_segmentation(self, t_us: int) -> np.ndarray:
        """(H, W) int32 geom id per pixel, -1 for background (LEDs of the active step shown)."""
        return self._render(int(t_us), "seg")

    def render_outside(self, t_us: int, width: int = 320, height: int = 240, azimuth: float = 140.0,
                       elevation: float = -30.0, distance: float = 1.6, lookat=(-0.2, 0.0, 0.2)) -> np.ndarray:
        """(H, W, 3) uint8 view of the rig from outside (for figures), active LEDs lit."""
        t_us = int(t_us)
        self._set_time(t_us)
        step = self.step_at(t_us)
        with mujoco.Renderer(self.model, height=height, width=width) as r:
            cam = mujoco.MjvCamera()
            cam.azimuth, cam.elevation, cam.distance = azimuth, elevation, distance
            cam.lookat[:] = lookat
            opt = mujoco.MjvOption()
            opt.geomgroup[:] = [1, 1, 1, 0, 0, 0]
            if step is not None and step.leds is not None:
                opt.geomgroup[LED_GROUP[step.leds]] = 1
            self.leds.show(self.model, np.ones(4, dtype=bool))
            r.update_scene(self.data, camera=cam, scene_option=opt)
            return r.render().copy()

    # ------------------------------------------------------------------ ground truth
    def ground_truth(self, t_us) -> dict:
        """Ground truth at times t_us (T,) int: see docs/scene.md.

        cam_pose (T, 4, 4) world-from-camera, OpenCV axes; joints (T, 6) rad; object_pose (T, 7)
        pos m + quat wxyz; led_px (T, 4, 2) pixels, NaN outside LED steps; led_visible (T, 4) bool
        (in the image and not occluded, by a ray from the optical centre); led_state (T, 4) bool;
        grasps_px (T, G, 4, 2) every grasp candidate's corners.
        """
        t = np.atleast_1d(np.asarray(t_us, dtype=np.int64))
        n, G = len(t), len(self.grasps_world)
        K = self.camera.K
        W, H = self.camera.width, self.camera.height
        out = {
            "cam_pose": np.zeros((n, 4, 4)), "joints": np.zeros((n, 6)), "object_pose": np.zeros((n, 7)),
            "led_px": np.full((n, 4, 2), np.nan), "led_visible": np.zeros((n, 4), dtype=bool),
            "led_state": self.led_state(t), "grasps_px": np.zeros((n, G, 4, 2)),
        }
        m, d = self.model, self.data
        gid = np.zeros(1, dtype=np.int32)
        hit = np.zeros((n, 4), dtype=bool)
        leds = np.full((n, 4, 3), np.nan)
        groups = {}
        for w in LED_GROUP:
            groups[w] = np.array([1, 1, 1, 0, 0, 0], dtype=np.uint8)
            groups[w][LED_GROUP[w]] = 1
        for i, ti in enumerate(t):
            self._set_time(int(ti))
            P = self._cam_pose()
            out["cam_pose"][i] = P
            out["joints"][i] = d.qpos[self.arm.qadr]
            out["object_pose"][i] = d.qpos[self.obj.qadr:self.obj.qadr + 7]
            step = self.step_at(int(ti))
            if step is None or step.leds is None:
                continue
            pts = leds[i] = self.led_world[step.leds]
            for k in range(4):
                # Ray to a point just inside the LED's top face: visible iff that LED is hit first.
                target = pts[k] - [0.0, 0.0, 1e-4]
                mujoco.mj_ray(m, d, P[:3, 3], target - P[:3, 3], groups[step.leds], 1, self.arm.cam_body, gid)
                hit[i, k] = gid[0] == self.leds.geom[step.leds][k]
        out["grasps_px"] = project(self.grasps_world, out["cam_pose"], K)[0]
        uv, z = project(leds, out["cam_pose"], K, per_pose=True)
        out["led_px"] = uv
        with np.errstate(invalid="ignore"):
            inside = (z > 0) & (uv[..., 0] >= -0.5) & (uv[..., 0] <= W - 0.5) & (uv[..., 1] >= -0.5) \
                & (uv[..., 1] <= H - 0.5)
        out["led_visible"] = hit & inside
        return out

    def project_world(self, points_world: np.ndarray, t_us) -> np.ndarray:
        """Pixel positions of fixed world points (N, 3) at times (T,) -> (T, N, 2)."""
        t = np.atleast_1d(np.asarray(t_us, dtype=np.int64))
        poses = np.zeros((len(t), 4, 4))
        for i, ti in enumerate(t):
            self._set_time(int(ti))
            poses[i] = self._cam_pose()
        return project(points_world, poses, self.camera.K)[0]

    def facts(self) -> SceneFacts:
        """The episode's fixed scene facts (evgrasp.scene.SceneFacts, the file's ``/scene`` group)."""
        return SceneFacts(object_name=self.config.object_name, led_world=dict(self.led_world),
                          led_periods_us=self.led_periods_us.copy(), led_phase_us=self.led_phase_us.copy(),
                          grasps_world=self.grasps_world.copy(), grasps_good=self.grasps_good.copy(),
                          grasps_reason=self.grasps_reason, grasp_index=dict(self.grasp_index), flicker=self.flicker,
                          led_visibility={k: v.copy() for k, v in self.led_visibility.items()})

    def config_dict(self) -> dict:
        """JSON-able full configuration (config fields + seed + derived scene facts)."""
        d = dataclasses.asdict(self.config)
        d["led_periods_us"] = list(d["led_periods_us"])
        d["seed"] = self.seed
        d["table_texture"] = self.table_texture  # the kind drawn for this episode (None: plain)
        d["led_phase_us"] = self.led_phase_us.tolist()
        d["grasp_index"] = dict(self.grasp_index)
        d["led_visibility"] = {k: v.tolist() for k, v in self.led_visibility.items()}
        d["arm_base_pos_m"] = list(self.arm.base_pos_m)
        d["steps"] = [dataclasses.asdict(s) for s in self.steps]
        d["motion_period_starts_us"] = self.motion_period_starts_us.tolist()  # ground truth of eq. (1)'s period
        if self.optics.active:
            d["led_optics_draw"] = {k: np.asarray(v).tolist() for k, v in self.optics_draw.items()}
        json.dumps(d)  # fails loudly if something is not JSON-able
        return d

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __del__(self):
        try:
            self.close()
        except Exception:  # noqa: BLE001
            pass


def _read_pixels(r: mujoco.Renderer, depth: bool = False):
    """Render the scene of ``r`` (after update_scene) once and read the colour, (H, W, 3) uint8, and with
    ``depth`` also the depth, (H, W) float32 metres along the optical axis: the arrays ``r.render()`` gives
    in its RGB and depth modes (rows top first), from one render and without its extra copies."""
    if r._gl_context:
        r._gl_context.make_current()
    H, W = r.height, r.width
    rgb = np.empty((H, W, 3), np.uint8)
    z = np.empty((H, W), np.float32) if depth else None
    mujoco.mjr_render(r._rect, r._scene, r._mjr_context)
    mujoco.mjr_readPixels(rgb, z, r._rect, r._mjr_context)
    rgb = np.ascontiguousarray(rgb[::-1])  # OpenGL rows bottom first
    if not depth:
        return rgb
    # mujoco.Renderer's depth mapping (reversed Z, float32 matrix values, float64 conversion)
    m = r.model
    far, near = np.float32(m.vis.map.zfar * m.stat.extent), np.float32(m.vis.map.znear * m.stat.extent)
    c = np.float32(-0.5) * (-(far + near) / (far - near)) - np.float32(0.5)
    d = np.float32(-0.5) * (-(np.float32(2) * far * near) / (far - near))
    return rgb, np.ascontiguousarray((d / (z[::-1].astype(np.float64) + c)).astype(np.float32))


def widen_grasps(corners: np.ndarray, clearance_m: float) -> np.ndarray:
    """Move each rectangle's grasping edges apart along the closing direction (LED1 -> LED3).

    corners: (..., 4, 3) LED order.  The plates of an open gripper land `clearance_m` outside
    the contacts, so the annotated rectangle (and the LEDs at its corners) clears the object.
    """
    c = np.array(corners, dtype=np.float64)
    d = 0.5 * ((c[..., 2, :] - c[..., 0, :]) + (c[..., 3, :] - c[..., 1, :]))
    d /= np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-12)
    c[..., :2, :] -= clearance_m * d[..., None, :]
    c[..., 2:, :] += clearance_m * d[..., None, :]
    return c


