"""The background shift: the table texture (and the walls' from level 3) replaced at reset.

Textures come from robosuite's own library (``robosuite/models/assets/textures``), minus
the ones that picture objects (bread, can, cereal, lemon, soda). A texture's *departure*
from the default is the Euclidean distance between their CIELAB colour statistics
``(mean L*, mean a*, mean b*, std L*)``: how different the surface looks in colour,
brightness and contrast. The candidates are ranked by departure from the scene's own
default texture and split into five bands of (nearly) equal size; level ``l`` draws from
band ``l`` (:data:`BACKGROUND_LEVELS`).

The new image is written into the model's texture (resized to its size, on every cube
face) and uploaded to the render context (mujoco's ``mjr_uploadTexture``, which robosuite's
``MjRenderContext.upload_texture`` wraps), so the next frame shows it. The floor stays.
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import gymnasium as gym
import mujoco
import numpy as np

from vlascope_gym.perturb.base import SceneShiftWrapper, ShiftHook
from vlascope_gym.perturb.levels import LEVELS


@dataclass(frozen=True)
class BackgroundLevel:
    """One background level: which fifth of robosuite's textures, ranked by how far each
    one's colour statistics lie from the default texture's (CIELAB mean and lightness
    spread, see the module docstring), replaces the table texture, and whether the walls
    change too."""

    band: int
    walls: bool


BACKGROUND_LEVELS: dict[int, BackgroundLevel] = {
    lv: BackgroundLevel(band=lv, walls=lv >= 3) for lv in LEVELS
}

OBJECT_TEXTURES = frozenset({"bread", "can", "cereal", "lemon", "soda"})
"""robosuite textures that picture an object, not a surface."""

TABLE_GEOMS = r"table_visual"
WALL_GEOMS = r"wall_.*_visual"
"""robosuite's ``TableArena`` names for the table top's and the walls' visual geoms."""


def texture_dir() -> Path:
    """Where robosuite keeps its textures."""
    import robosuite

    return Path(robosuite.__file__).parent / "models" / "assets" / "textures"


@functools.lru_cache(maxsize=1)
def surface_textures() -> tuple[str, ...]:
    """The names (file stems) of robosuite's surface textures, sorted."""
    names = sorted(p.stem for p in texture_dir().glob("*.png"))
    return tuple(n for n in names if n not in OBJECT_TEXTURES)


@functools.lru_cache(maxsize=64)
def load_texture(name: str) -> np.ndarray:
    """A robosuite texture as an ``(H, W, 3)`` RGB uint8 array."""
    path = texture_dir() / f"{name}.png"
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise ValueError(f"no robosuite texture {name!r} (looked for {path})")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


@functools.lru_cache(maxsize=64)
def _resized(name: str, height: int, width: int) -> np.ndarray:
    return cv2.resize(load_texture(name), (width, height), interpolation=cv2.INTER_AREA)


def colour_stats(rgb: np.ndarray) -> np.ndarray:
    """``(mean L*, mean a*, mean b*, std L*)`` of an RGB uint8 image (at most 128 px)."""
    small = cv2.resize(rgb, (128, 128), interpolation=cv2.INTER_AREA)
    lab = cv2.cvtColor(small.astype(np.float32) / 255.0, cv2.COLOR_RGB2Lab).reshape(-1, 3)
    return np.array([*lab.mean(axis=0), lab[:, 0].std()])


@functools.lru_cache(maxsize=64)
def _library_stats(name: str) -> np.ndarray:
    return colour_stats(load_texture(name))


def departure_bands(default_rgb: np.ndarray) -> list[list[tuple[str, float]]]:
    """Five bands of ``(texture, departure)``, least to most different from ``default_rgb``.

    A library texture within 1 unit of the default (the default itself) is left out.
    """
    ref = colour_stats(default_rgb)
    ranked = sorted((float(np.linalg.norm(_library_stats(n) - ref)), n) for n in surface_textures())
    ranked = [(n, round(d, 3)) for d, n in ranked if d >= 1.0]
    cuts = np.array_split(np.arange(len(ranked)), len(LEVELS))
    return [[ranked[i] for i in cut] for cut in cuts]


class _Texture:
    """One model texture: its pixels as a writable view, and how to show new ones."""

    def __init__(self, model, tex_id: int):
        self.id = tex_id
        h, w, c = model.tex_height[tex_id], model.tex_width[tex_id], model.tex_nchannel[tex_id]
        adr = model.tex_adr[tex_id]
        self.pixels = model.tex_data[adr : adr + h * w * c].reshape(h, w, c)
        self.face = (w, w) if h % w == 0 else (h, w)  # cube textures stack square faces
        self.default = self.pixels.copy()
        self.showing: str | None = None  # None: the default

    def show(self, name: str | None) -> bool:
        """Write texture ``name`` (None: the default); True if the pixels changed."""
        if name == self.showing:
            return False
        if name is None:
            self.pixels[:] = self.default
        else:
            h, w = self.face
            face = _resized(name, h, w)
            reps = self.pixels.shape[0] // h
            rgb = np.tile(face, (reps, 1, 1))
            self.pixels[..., :3] = rgb
            if self.pixels.shape[2] == 4:
                self.pixels[..., 3] = 255
        self.showing = name
        return True


def _geom_textures(model, pattern: str) -> tuple[list[int], list[str]]:
    """RGB texture ids of the geoms whose names match ``pattern``, and those geoms."""
    geoms, textures = [], []
    role = int(mujoco.mjtTextureRole.mjTEXROLE_RGB)
    for g in range(model.ngeom):
        name = model.geom_id2name(g)
        if name and re.fullmatch(pattern, name):
            geoms.append(name)
            mat = model.geom_matid[g]
            if mat >= 0 and model.mat_texid[mat, role] >= 0:
                textures.append(int(model.mat_texid[mat, role]))
    return sorted(set(textures)), geoms


def _users(model, tex_id: int) -> set[str]:
    role = int(mujoco.mjtTextureRole.mjTEXROLE_RGB)
    mats = {m for m in range(model.nmat) if model.mat_texid[m, role] == tex_id}
    return {
        model.geom_id2name(g) or f"geom {g}"
        for g in range(model.ngeom)
        if model.geom_matid[g] in mats
    }


def find_surfaces(model, table_geoms: str, wall_geoms: str) -> dict[str, list[int]]:
    """The table's and the walls' texture ids; a ValueError if either is missing or is
    shared with a geom outside its surface (changing it would change that geom too)."""
    found = {}
    for surface, pattern in (("table", table_geoms), ("walls", wall_geoms)):
        textures, geoms = _geom_textures(model, pattern)
        if not textures:
            raise ValueError(
                f"BackgroundShift found no textured geom matching {pattern!r} for the {surface} "
                f"(matching geoms: {geoms or 'none'}); pass {surface.rstrip('s')}_geoms= naming "
                f"the {surface}' visual geoms"
            )
        for tex in textures:
            others = sorted(_users(model, tex) - set(geoms))
            if others:
                raise ValueError(
                    f"the {surface} texture {tex} is also used by {others}; BackgroundShift would "
                    f"repaint them too. Give the {surface} a texture of its own."
                )
        found[surface] = textures
    return found


class _BackgroundHook(ShiftHook):
    def __init__(self, level: int, table_geoms: str, wall_geoms: str):
        super().__init__()
        self.level, self.table_geoms, self.wall_geoms = level, table_geoms, wall_geoms

    def check(self, env: Any) -> None:
        find_surfaces(env.sim.model, self.table_geoms, self.wall_geoms)

    def record(self, sim) -> dict[str, Any]:
        surfaces = find_surfaces(sim.model, self.table_geoms, self.wall_geoms)
        textures = {s: [_Texture(sim.model, t) for t in ids] for s, ids in surfaces.items()}
        bands = {s: departure_bands(texs[0].default[..., :3]) for s, texs in textures.items()}
        return {"textures": textures, "bands": bands}

    def _show(self, sim, choice: dict[str, str | None]) -> None:
        changed = []
        for surface, textures in self.model_defaults(sim)["textures"].items():
            changed += [t.id for t in textures if t.show(choice.get(surface))]
        context = sim._render_context_offscreen
        if context is not None:  # a context made later uploads the model's pixels itself
            for tex_id in changed:
                context.upload_texture(tex_id)

    def restore(self, env: Any) -> None:
        self._show(env.sim, {})

    def on_before_observation(self, env: Any) -> dict[str, Any]:
        bands = self.model_defaults(env.sim)["bands"]
        spec = BACKGROUND_LEVELS[self.level]
        choice: dict[str, str | None] = {}
        applied: dict[str, Any] = {}
        for surface in ("table", "walls") if spec.walls else ("table",):
            band = bands[surface][spec.band - 1]
            name, departure = band[int(self.rng.integers(len(band)))]
            choice[surface] = name
            applied[f"{surface}_texture"] = name
            applied[f"{surface}_departure"] = departure
        self._show(env.sim, choice)
        return applied


class BackgroundShift(SceneShiftWrapper):
    """Replaces the table's texture, and from level 3 the walls' too, with robosuite's own.

    Level ``l`` draws from the ``l``-th fifth of robosuite's surface textures ranked by
    how far their colour statistics lie from the default's (see the module docstring);
    ``info["shift"]["params"]`` names the texture(s) and their departure. The floor and
    every object keep their appearance.

    Args:
        env: a robosuite env (robosuite's ``GymWrapper`` or the project's scene envs) with
            a robosuite ``TableArena`` or geoms named by the two patterns below.
        level: 1 (the most similar textures, table only) to 5 (the most different, table
            and walls).
        table_geoms / wall_geoms: regular expressions of the visual geoms' names.

    Example:
        >>> import gymnasium as gym, vlascope_gym
        >>> from vlascope_gym.perturb import BackgroundShift
        >>> env = BackgroundShift(gym.make("vlascope/LiberoSpatial-v0", camera_size=64), 4)
        >>> obs, info = env.reset(seed=0)
        >>> sorted(k for k in info["shift"]["params"] if k.endswith("_texture"))
        ['table_texture', 'walls_texture']
    """

    shift_type = "background"
    levels = BACKGROUND_LEVELS

    @classmethod
    def describe(cls, level: int) -> str:
        b = BACKGROUND_LEVELS[level]
        surfaces = "table and walls" if b.walls else "table only"
        return f"texture from departure band {b.band}/5, {surfaces}"

    def __init__(
        self,
        env: gym.Env,
        level: int,
        *,
        table_geoms: str = TABLE_GEOMS,
        wall_geoms: str = WALL_GEOMS,
    ):
        hook = _BackgroundHook(level, table_geoms, wall_geoms)
        super().__init__(env, level, hook, table_geoms=table_geoms, wall_geoms=wall_geoms)

    def draw(self, rng: np.random.Generator) -> dict[str, Any]:
        return {}  # the textures depend on the model's defaults: the hook draws them
