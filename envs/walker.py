"""``metarobo/Walker-v0``: the metamaterial walker on a floor, steered by its actuator's (f, A).

The task (action mapping, observation, reward, termination; :class:`envs.task.WalkerTask`) is
written once; two models of its dynamics (``model=``) plug into it:

* ``"full"`` (default): the full floor model (metarobo.walker: 11 x 5 blocks, hinges, contact,
  gravity, penalty floor, regularised friction, free strut) simulated over every control period for
  all sub-envs in one batched native Verlet run, with the stage's own stroke
  (:class:`envs.full_model.FullWalkerBatch`).
* ``"map"``: a reduced model. The full model is tabulated once per design and floor as a *gait map*:
  for a grid of drive frequencies and amplitudes, the steady body velocity, the body tilt (mean and
  oscillation) and the foot's path relative to the body over the drive phase. The env integrates,
  per control period and for all sub-envs in one batched torch call, the drive phase
  (phi += 2 pi f dt), the body velocity as a first-order lag towards the map's steady velocity at
  the current (f, A) (v' = v_ss + (v - v_ss) exp(-dt / tau), x += mean v dt), tilt = tilt_mean +
  tilt_amp sin(phi) and the foot from the map's Fourier series at phi (:class:`envs.map_model.WalkerBatch`).

Action (float32 Box(-1, 1), shape (2,)): a0 -> frequency f = f_min + (a0 + 1)/2 (f_max - f_min) (Hz);
a1 -> amplitude fraction u = (a1 + 1)/2 and A = A_min + u (A_lim(f) - A_min) (mm), A_lim(f) the
Xeryon envelope (2 pi f A <= 400 mm/s, half travel, triangle-corner acceleration for the moving mass),
so every action is a feasible stage command. Out-of-range actions are clipped and counted
(``info["n_clipped_actions"]``), non-finite entries replaced by 0 and counted.

Observation (float32, shape (9,)), all from quantities a user can measure on the robot:
0 forward body velocity / 10 mm/s (full model: the mean over the last control period); 1 body tilt /
0.01 rad; 2, 3 sin and cos of the drive phase;
4 actuator stroke s / A_cap (s in mm, triangle wave); 5 frequency, 6 amplitude fraction, both
rescaled to [-1, 1] as the action; 7, 8 foot displacement from the body's rest offset, x and y in mm.

Reward (per step): forward velocity (mm/s, mean over the control period) minus
``smoothness_penalty`` * |a - a_prev|^2 (mm/s per unit action change squared) minus
``fall_penalty`` (mm/s) on the step that terminates by falling. Termination: the body tilts past
60 deg (map: the map marks the current actuation as falling) or the state goes non-finite.
Truncation: after ``episode_time_s``.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from pathlib import Path
from typing import ClassVar

import gymnasium as gym
import numpy as np
import torch

from envs.map_model import WalkerBatch
from envs.task import OBS_BOUND, OBS_DIM, WalkerSettings, clip_actions, make_spaces  # noqa: F401  (re-exported)
from metarobo.config import VelocitySection, load_checked
from metarobo.errors import ConfigError
from metarobo.scene import Scene, scene_from_config
from metarobo.walker import GaitMap, build_gait_map, design_hash, floor_params

__all__ = ["DEFAULT_CONFIG", "DEFAULT_MAP", "MODELS", "OBS_DIM", "WalkerBatch", "WalkerEnv", "WalkerSettings", "clip_actions", "load_gait_map", "make_batch",
           "make_spaces", "render_frame", "walker_scene"]

_ROOT = Path(__file__).resolve().parents[1]
#: the walker design the env uses by default: the velocity-optimised design (walks to -x)
DEFAULT_CONFIG = _ROOT / "experiments" / "walker_velocity_found.yaml"
#: the shipped gait map of DEFAULT_CONFIG with the default floor
DEFAULT_MAP = Path(__file__).resolve().parent / "data" / "walker_gait_map.npz"
#: grid of the gait map built for a new design or floor: frequencies (Hz) and amplitude fractions
MAP_FREQUENCIES_HZ = np.arange(6.0, 30.01, 3.0)
MAP_AMP_FRACTIONS = np.linspace(0.0, 1.0, 5)


def walker_scene(config: str | Path | None = None) -> Scene:
    """The scene of a walker config (default :data:`DEFAULT_CONFIG`), its keys checked; it needs a strut."""
    scene = scene_from_config(load_checked(config or DEFAULT_CONFIG, "experiment"))
    if not scene.struts:
        raise ConfigError(f"{config}: the walker config needs a strut (body-mounted actuator)")
    return scene


def load_gait_map(config: str | Path | None = None, floor: dict | None = None, settings: WalkerSettings = WalkerSettings(),
                  cache_dir: str | Path | None = None) -> tuple[GaitMap, object]:
    """The gait map (and scene) of a walker config and floor: the shipped map when it matches the
    design, floor and actuator settings; else a cached one; else built with the full model (several
    minutes on 2 CPU cores) and cached in ``cache_dir`` (default ~/.cache/metarobo)."""
    scene = walker_scene(config)
    floor = {**floor_params(scene), **(floor or {})}
    key = design_hash(scene, floor)
    wanted = {"moving_mass_g": settings.moving_mass_g, "amplitude_min_mm": settings.amplitude_min_mm, "amplitude_cap_mm": settings.amplitude_cap_mm}
    cache = Path(cache_dir) if cache_dir is not None else Path.home() / ".cache" / "metarobo"
    for path in (DEFAULT_MAP, cache / f"walker_gait_map_{key}.npz"):
        if path.exists():
            gmap = GaitMap.load(path)
            if gmap.meta.get("design_hash") == key and all(gmap.meta.get(k) == v for k, v in wanted.items()):
                _check_covers(gmap, settings)
                return gmap, scene
    warnings.warn(f"no gait map for this walker design/floor/actuator (hash {key}) in {DEFAULT_MAP} or {cache}: building it with the"
                  f" full floor model ({len(MAP_FREQUENCIES_HZ) * len(MAP_AMP_FRACTIONS)} actuations, several minutes)", stacklevel=2)
    gmap = build_gait_map(scene, MAP_FREQUENCIES_HZ, MAP_AMP_FRACTIONS, settings.amplitude_min_mm, settings.amplitude_cap_mm,
                          settings.moving_mass_g, floor=floor)
    cache.mkdir(parents=True, exist_ok=True)
    gmap.save(cache / f"walker_gait_map_{key}.npz")
    _check_covers(gmap, settings)
    return gmap, scene


#: the env's dynamics: "full" simulates the floor model every control period (envs/full_model.py),
#: "map" interpolates the gait map (the reduced model of the module docstring)
MODELS = ("full", "map")


def design_forward(settings: WalkerSettings, config: str | Path | None = None) -> WalkerSettings:
    """``settings`` with the forward direction filled in where it is None: the design's own, its
    config's ``velocity.forward`` (-1: it walks to -x; default +1)."""
    if settings.forward is not None:
        return settings
    return dataclasses.replace(settings, forward=VelocitySection.of(load_checked(config or DEFAULT_CONFIG, "experiment")).forward)


def make_batch(model: str, n: int, config: str | Path | None = None, floor: dict | None = None, settings: WalkerSettings = WalkerSettings(),
               cache_dir: str | Path | None = None):
    """(batch of ``n`` walkers, scene, hash of the design and floor) for ``model`` "full" or "map";
    the batch's settings (``batch.s``) have the forward direction filled in (:func:`design_forward`)."""
    settings = design_forward(settings, config)
    if model == "map":
        if settings.actuator != "ideal":
            raise ConfigError(f"actuator {settings.actuator!r} needs model 'full' (the gait map is tabulated for the ideal stroke)")
        gmap, scene = load_gait_map(config, floor, settings, cache_dir)
        return WalkerBatch(gmap, settings, n), scene, gmap.meta.get("design_hash")
    if model != "full":
        raise ConfigError(f"model must be one of {MODELS}, got {model!r}")
    from envs.full_model import FullWalkerBatch

    scene = walker_scene(config)
    return FullWalkerBatch(scene, settings, n, floor), scene, design_hash(scene, {**floor_params(scene), **(floor or {})})


def _check_covers(gmap: GaitMap, settings: WalkerSettings) -> None:
    lo, hi = settings.frequency_range_hz
    if lo < gmap.frequency_hz[0] - 1e-9 or hi > gmap.frequency_hz[-1] + 1e-9:
        raise ConfigError(f"frequency_range_hz {settings.frequency_range_hz} is outside the gait map's {gmap.frequency_hz[0]:g}..{gmap.frequency_hz[-1]:g} Hz")


class WalkerEnv(gym.Env):
    """One walker (see the module docstring for action, observation, reward and termination).

    Args:
        render_mode: None or "rgb_array" (frames of the design moved with the body, the foot marker
            and the floor).
        config: walker experiment config (YAML/TOML) with the design and strut; default
            experiments/walker_velocity_found.yaml (DEFAULT_CONFIG).
        floor: floor parameters overriding the config's (stiffness_n_mm, delta_mm, mu,
            slip_velocity_mm_s, damping_n_s_mm); with ``model="map"`` a new design or floor builds
            its gait map with the full model once (minutes) and caches it.
        cache_dir: where built gait maps are cached (default ~/.cache/metarobo).
        model: "full" (default: the floor model simulated every control period) or "map" (the
            gait-map reduced model).
        actuator (a setting): "ideal" (default: the strut makes the commanded stroke, turning in
            zero time) or "stage" (full model only: the stroke the Xeryon makes of it when
            streamed, :class:`metarobo.hardware.stage.StreamedStage`; the observed stroke is the
            stage's position).
        **settings: fields of :class:`WalkerSettings` (control_period_s, episode_time_s, ...).

    It truncates an episode itself after ``episode_time_s``; ``gymnasium.make`` adds a TimeLimit of
    the registration's ``max_episode_steps``, the same step count at the default settings (with
    other settings pass ``max_episode_steps=round(episode_time_s / control_period_s)`` to ``make``).
    """

    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(self, render_mode: str | None = None, config: str | Path | None = None, floor: dict | None = None,
                 cache_dir: str | Path | None = None, model: str = "full", **settings) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ConfigError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.model = model
        self.batch, self.scene, self.model_hash = make_batch(model, 1, config, floor, WalkerSettings(**settings), cache_dir)
        self.settings = self.batch.s
        self.render_mode = render_mode
        self.observation_space, self.action_space = make_spaces()
        self.n_clipped = 0
        self.metadata = {**self.metadata, "render_fps": round(1 / self.settings.control_period_s)}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        phase = float(self.np_random.uniform(0.0, 2 * math.pi))
        start = np.asarray((options or {}).get("action", self.np_random.uniform(-1.0, 1.0, 2)), dtype=np.float32)
        self.batch.reset(torch.tensor([0]), torch.tensor([phase]), torch.as_tensor(clip_actions(start[None])[0]))
        self.n_clipped = 0
        return self.batch.observe()[0].numpy(), self._info(torch.zeros(1))

    def step(self, action):
        a, changed = clip_actions(np.asarray(action).reshape(1, -1))
        self.n_clipped += int(changed.sum())
        reward, fwd, term, trunc = self.batch.step(torch.from_numpy(a))
        obs = self.batch.observe()[0].numpy()
        return obs, float(reward[0]), bool(term[0]), bool(trunc[0] and not term[0]), self._info(fwd)

    def _info(self, fwd: torch.Tensor) -> dict:
        b = self.batch
        return {"x_mm": float(b.x[0]), "forward_velocity_mm_s": float(fwd[0]), "frequency_hz": float(b.f_hz[0]),
                "amplitude_mm": float(b.amp_mm[0]), "n_clipped_actions": self.n_clipped}

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        return render_frame(self.scene, self.batch, 0)


def render_frame(scene, batch: WalkerBatch, i: int, size: tuple[int, int] = (480, 240)) -> np.ndarray:
    """RGB frame (H, W, 3) uint8 of walker ``i``: the reference design moved by the body's x and
    tilt (a rigid schematic, not the deformed blocks), the foot marker and the floor."""
    from PIL import Image, ImageDraw

    w, h = size
    corners = scene.design.corners.detach().cpu().numpy().reshape(-1, 4, 2)
    st = scene.struts[0]
    centre = 0.5 * (corners[st.block_a].mean(0) + corners[st.block_b].mean(0))
    tilt = float(batch.observe()[i, 1]) * 0.01
    c, s = math.cos(tilt), math.sin(tilt)
    rot = np.array([[c, -s], [s, c]])
    pts = (corners - centre) @ rot.T + centre
    y0 = corners[..., 1].min()
    scale = 0.8 * w / (np.ptp(corners[..., 0]) + 1e-9)
    x_body = float(batch.x[i])

    def px(p: np.ndarray) -> list[tuple[float, float]]:
        return [(w / 2 + (q[0] - centre[0]) * scale, h - 20 - (q[1] - y0) * scale) for q in p]

    img = Image.new("RGB", (w, h), (250, 250, 250))
    draw = ImageDraw.Draw(img)
    draw.line([(0, h - 20), (w, h - 20)], fill=(60, 60, 60), width=2)
    for k in range(-6, 7):  # floor ticks every 10 mm, moving with the camera
        xt = w / 2 + (k * 10.0 - (x_body % 10.0)) * scale
        draw.line([(xt, h - 20), (xt - 6, h - 10)], fill=(120, 120, 120))
    for blk in pts:
        draw.polygon(px(blk), fill=(200, 210, 230), outline=(40, 60, 120))
    foot = corners[scene.endeffector].mean(0) + batch.observe()[i, 7:9].numpy()
    fx, fy = px(foot[None])[0]
    draw.ellipse([fx - 4, fy - 4, fx + 4, fy + 4], fill=(220, 40, 40))
    draw.text((6, 6), f"x = {x_body:+.1f} mm  f = {float(batch.f_hz[i]):.1f} Hz  A = {float(batch.amp_mm[i]):.2f} mm", fill=(0, 0, 0))
    return np.asarray(img, dtype=np.uint8)

