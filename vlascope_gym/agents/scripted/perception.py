"""The scripted agent's eyes: the scene's objects found by colour and shape in one RGB frame.

:class:`Perception` turns an ``agentview`` frame into a :class:`SceneEstimate`: image
detections of the two black bowls, the white plate and ramekin, the red cookie box, the
stove and the wooden cabinet, each back-projected through the agent's camera (the *nominal*
one, :class:`~vlascope_gym.agents.scripted.camera.NominalCamera`, unless
:mod:`~vlascope_gym.agents.scripted.calibration` fitted another) onto the height of the
surface it stands on (:mod:`~vlascope_gym.agents.scripted.prior`).

How each object is found (HSV, full 0-255 ranges; thresholds fitted on in-distribution
frames, see ``tests/test_scripted_agent.py``):

- black bowls: dark, unsaturated pixels (V < 55). A bowl is a dark blob that holds
  *core* pixels (V < 16: the shaded inside of a bowl, darker than anything else on the
  table). The stove's glass is as dark as a bowl's outside, so a dark blob that holds the
  stove's red rings is the stove, and a bowl standing on it is found from its core pixels
  alone.
- plate: saturated white (V >= 244, S < 8), the largest such blob of plate size on the
  table; ramekin: a smaller white blob, or the white pixels right under a bowl of the
  right width (a bowl standing on it hides its top).
- cookie box: red (hue within 14 of 0, S > 140) with a cream label; stove: red rings on
  dark glass; cabinet: wood colour (hue 12-34, S 55-140).

The robot is masked out: its base (fixed) and a box around the hand (from the hand's
position in ``robot_state``), since the arm's black joint caps look like bowls.

Every choice here is a plausible one a learned policy could also make, and each breaks in a
way a VLA's perception breaks: light and background change the colours, noise smears the
blobs and shadows add dark ones, distractors add blobs, and a moved camera puts everything
somewhere else.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from vlascope_gym.agents.scripted import prior
from vlascope_gym.agents.scripted.camera import NominalCamera, PinholeCamera

__all__ = ["Perception", "SceneEstimate", "Blob", "BowlDetection", "CabinetDetection"]

# Colour thresholds (HSV, OpenCV's full 0-255 hue).
_DARK_V, _DARK_S = 55, 110
_CORE_V = 16
_WHITE_V, _WHITE_S = 244, 8
_GREY_V, _GREY_S = 60, 6
_RED_HUE, _RED_S, _RED_V = 14, 140, 60
_WOOD_HUE, _WOOD_S, _WOOD_V = (12, 34), (55, 140), 50


# Heights (world z) at which a blob's centroid back-projects onto the object's centre
# (fitted on in-distribution frames); the ratio of a bowl's true distance to the one its
# apparent width gives, for a 9 cm rim.
BOX_CENTROID_HEIGHT = 0.915
PLATE_CENTROID_HEIGHT = 0.905
PLATE_BIAS = np.array([0.0033, 0.0040, 0.0])  # its shaded side is not saturated white
RAMEKIN_CENTROID_HEIGHT = 0.925
_WIDTH_DISTANCE = 1.06
_HEIGHT_DISTANCE = 0.925

# The robot's fixed base and pedestal (world boxes: x, y, z ranges), hidden from perception;
# they start at the table's far edge and height, below which the table hides them.
_BASE_BOXES = (
    ((-1.0, -0.50), (-0.30, 0.30), (0.90, 1.00)),
    ((-0.80, -0.55), (-0.12, 0.12), (0.90, 1.30)),
)
# Around the hand: along the fingers' closing axis, across it, and vertically (m).
_HAND_HALF_JAW, _HAND_HALF_ACROSS, _HAND_BELOW, _HAND_ABOVE = 0.12, 0.06, 0.03, 0.24


@dataclass
class Blob:
    """One connected region of a colour mask in the upright image.

    Attributes:
        uv: centroid ``(u, v)`` (pixels, continuous coordinates).
        area: pixel count.
        bbox: ``(u0, v0, u1, v1)`` inclusive-exclusive pixel bounds.
        width: the widest row's extent (pixels).
        occluded: whether it touches the robot's mask or the image border.
        world: the centroid back-projected onto the object's height (world ``x, y, z``).
        spread: the pixels' covariance ``(2, 2)`` in ``(u, v)`` (px^2): its shape in the image.
    """

    uv: np.ndarray
    area: int
    bbox: tuple[int, int, int, int]
    width: float
    occluded: bool
    world: np.ndarray
    spread: np.ndarray = field(default_factory=lambda: np.zeros((2, 2)))

    @property
    def placed(self) -> bool:
        """Whether ``world`` is somewhere: a camera (a badly fitted one) that sees the blob
        above its horizon puts it nowhere on the object's plane."""
        return bool(np.all(np.isfinite(self.world)))


@dataclass
class BowlDetection(Blob):
    """A bowl blob and the surface it is judged to stand on.

    Attributes:
        support: a key of :data:`~vlascope_gym.agents.scripted.prior.SUPPORT_HEIGHTS`.
        positions: support -> the bowl's position (world, its bottom's centre) if it stood
            on that support; ``world`` is ``positions[support]``.
        from_core: found from its darkest pixels only (standing on the stove's glass).
        distance: distance to the camera estimated from its apparent width (m).
    """

    support: str = "table"
    positions: dict[str, np.ndarray] = field(default_factory=dict)
    from_core: bool = False
    distance: float = float("nan")


@dataclass
class CabinetDetection(Blob):
    """The wooden cabinet: ``world`` is its top face's centre; ``drawer_opening`` how far
    (m) its top drawer is judged open (0 when closed or not judged)."""

    drawer_opening: float = 0.0


@dataclass
class SceneEstimate:
    """What one frame shows. Missing objects are None; ``bowls`` may hold 0 to many blobs."""

    bowls: list[BowlDetection]
    plate: Blob | None
    ramekin: Blob | None
    cookie_box: Blob | None
    flat_stove: Blob | None
    wooden_cabinet: CabinetDetection | None
    mask_fractions: dict[str, float]
    """Fraction of the image in each colour mask (dark, core, white, red, wood)."""

    def object(self, name: str) -> Blob | None:
        """The detection of a non-bowl object by name (``"table"`` is never detected)."""
        return getattr(self, name, None) if name != "bowls" else None


class Perception:
    """Finds the scene's objects in ``agentview`` frames of one size.

    Args:
        size: the side of the square frames (the env's ``camera_size``).
        camera: the camera to back-project with (a :class:`PinholeCamera` of that size);
            LIBERO's nominal ``agentview`` by default.

    Example:
        >>> import gymnasium as gym, vlascope_gym
        >>> env = gym.make("vlascope/LiberoSpatial-v0", task_id=0, camera_size=128)
        >>> obs, _ = env.reset(seed=0, options={"init_state_id": 0})
        >>> scene = Perception(128).perceive(obs["agentview_image"], obs["robot_state"])
        >>> len(scene.bowls), scene.plate is not None
        (2, True)
    """

    def __init__(self, size: int, camera: PinholeCamera | None = None):
        self.camera = NominalCamera(size) if camera is None else camera
        if self.camera.size != size:
            raise ValueError(f"camera is for {self.camera.size} px frames, not {size} px")
        self.size = self.camera.size
        self._scale = self.size / 256.0
        self._base_mask = self._polygon_mask(self._box_corners(_BASE_BOXES))
        k = max(1, round(2 * self._scale))
        self._open_kernel = np.ones((k, k), np.uint8)
        self._bridge_kernel = np.ones((1, 2 * k + 1), np.uint8)

    # ---------------------------------------------------------------- masks
    def _box_corners(self, boxes) -> list[np.ndarray]:
        out = []
        for xs, ys, zs in boxes:
            corners = np.array([[x, y, z] for x in xs for y in ys for z in zs])
            out.append(self.camera.project(corners))
        return out

    def _polygon_mask(self, polygons) -> np.ndarray:
        mask = np.zeros((self.size, self.size), np.uint8)
        for uv in polygons:
            uv = uv[np.all(np.isfinite(uv), axis=1)]
            if len(uv) >= 3:
                hull = cv2.convexHull(np.round(uv - 0.5).astype(np.int32))
                cv2.fillConvexPoly(mask, hull, 1)
        return mask.astype(bool)

    def robot_mask(self, robot_state: np.ndarray) -> np.ndarray:
        """Pixels the robot may cover: its base, and a box around the hand."""
        eef = np.asarray(robot_state[:3], dtype=float)
        jaw = _jaw_axis(robot_state)
        across = np.array([-jaw[1], jaw[0], 0.0])
        corners = [
            eef + a * _HAND_HALF_JAW * jaw + b * _HAND_HALF_ACROSS * across + [0, 0, z]
            for a in (-1, 1)
            for b in (-1, 1)
            for z in (-_HAND_BELOW, _HAND_ABOVE)
        ]
        hand = self._polygon_mask([self.camera.project(np.array(corners))])
        return hand | self._base_mask

    # ------------------------------------------------------------- perceive
    def perceive(self, image: np.ndarray, robot_state: np.ndarray) -> SceneEstimate:
        """Detect the objects in one observation image (the env's orientation: upside down)."""
        image = np.asarray(image)
        if image.shape != (self.size, self.size, 3) or image.dtype != np.uint8:
            raise ValueError(
                f"expected an agentview image of shape ({self.size}, {self.size}, 3) and dtype "
                f"uint8; got shape {image.shape} and dtype {image.dtype}"
            )
        upright = np.ascontiguousarray(image[::-1])
        hsv = cv2.cvtColor(upright, cv2.COLOR_RGB2HSV_FULL)
        h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
        robot = self.robot_mask(robot_state)
        dark = (v < _DARK_V) & (s < _DARK_S)
        core = v < _CORE_V
        white = (v >= _WHITE_V) & (s < _WHITE_S)
        grey = (s < _GREY_S) & (v > _GREY_V)
        red = ((h < _RED_HUE) | (h > 255 - _RED_HUE)) & (s > _RED_S) & (v > _RED_V)
        wood = (
            (h >= _WOOD_HUE[0]) & (h <= _WOOD_HUE[1]) & (s >= _WOOD_S[0]) & (s <= _WOOD_S[1])
        ) & (v > _WOOD_V)
        fractions = {
            name: float(m.mean())
            for name, m in (("dark", dark), ("core", core), ("white", white), ("red", red))
        }
        fractions["wood"] = float(wood.mean())

        cookie_box, stove_rings, box_outline = self._find_red(red, dark, robot)
        stove = self._find_stove(dark, stove_rings, robot)
        cabinet = self._find_cabinet(wood, v, robot)
        plate = self._find_plate(white & ~box_outline, robot)
        bowls = self._find_bowls(dark, core, robot, stove)
        not_ramekin = box_outline | robot
        if plate is not None:
            not_ramekin |= self._grown(plate, 3)
        ramekin = self._find_ramekin(grey & ~not_ramekin, robot)
        scene = SceneEstimate(
            bowls=bowls,
            plate=plate,
            ramekin=ramekin,
            cookie_box=cookie_box,
            flat_stove=stove,
            wooden_cabinet=cabinet,
            mask_fractions=fractions,
        )
        for bowl in bowls:
            self._judge_support(bowl, red, wood, grey & ~white)
        return scene

    # -------------------------------------------------------------- helpers
    def _components(self, mask: np.ndarray, min_area: float) -> list[tuple[np.ndarray, np.ndarray]]:
        """``(rows, cols)`` of each 8-connected region of ``mask`` with at least ``min_area``
        pixels (``min_area`` at 256 px, scaled to this size), largest first."""
        n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), 8)
        keep = [i for i in range(1, n) if stats[i, cv2.CC_STAT_AREA] >= min_area * self._scale**2]
        keep.sort(key=lambda i: -stats[i, cv2.CC_STAT_AREA])
        out = []
        for i in keep:
            x, y, w, h = stats[i, :4]
            sub = labels[y : y + h, x : x + w] == i
            rows, cols = np.nonzero(sub)
            out.append((rows + y, cols + x))
        return out

    def _blob(self, rows, cols, height: float, occluder: np.ndarray) -> Blob:
        uv = np.array([cols.mean() + 0.5, rows.mean() + 0.5])
        u0, u1, v0, v1 = cols.min(), cols.max() + 1, rows.min(), rows.max() + 1
        lo = np.full(v1 - v0, self.size)
        hi = np.full(v1 - v0, -1)
        np.minimum.at(lo, rows - v0, cols)
        np.maximum.at(hi, rows - v0, cols)
        width = float(np.max(hi - lo + 1))
        edge = u0 == 0 or v0 == 0 or u1 == self.size or v1 == self.size
        pad = max(1, round(2 * self._scale))
        window = occluder[
            max(0, v0 - pad) : min(self.size, v1 + pad), max(0, u0 - pad) : min(self.size, u1 + pad)
        ]
        occluded = bool(edge or window.any())
        world = self.camera.back_project(uv, height)[0]
        spread = np.cov(np.stack([cols, rows]).astype(float)) if len(rows) > 1 else np.zeros((2, 2))
        box = (int(u0), int(v0), int(u1), int(v1))
        return Blob(uv, len(rows), box, width, occluded, world, spread)

    def _plane_area(self, rows, cols, height: float) -> float:
        """Area (m^2) on the plane ``z = height`` that the pixels cover."""
        if len(rows) == 0:
            return 0.0
        uv = np.stack([cols + 0.5, rows + 0.5], axis=1)
        c = uv.mean(axis=0)
        # One pixel's footprint near the centroid, from the back-projection's Jacobian.
        p = self.camera.back_project(np.array([c, c + [1, 0], c + [0, 1]]), height)
        if not np.all(np.isfinite(p)):
            return 0.0
        cell = abs(np.cross(p[1, :2] - p[0, :2], p[2, :2] - p[0, :2]))
        return float(len(rows) * cell)

    # -------------------------------------------------------------- finders
    def _find_red(self, red, dark, robot) -> tuple[Blob | None, np.ndarray, np.ndarray]:
        """The cookie box (red blobs on a light background, with the label they surround) and
        the stove's ring pixels (red blobs on dark glass). Also returns the box's filled
        outline, where white pixels are its label, not the ramekin."""
        rings = np.zeros_like(red)
        box_pixels = []
        for rows, cols in self._components(red & ~robot, 6):
            u0, u1, v0, v1 = cols.min(), cols.max() + 1, rows.min(), rows.max() + 1
            # Rings lie on the glass, which shows dark inside them and on both sides; a bowl
            # standing on the box darkens the box's outline, but the table beside it is light.
            w = max(2, (u1 - u0) // 4)
            left = dark[v0:v1, max(0, u0 - w) : u0]
            right = dark[v0:v1, u1 : u1 + w]
            sides = min(left.mean() if left.size else 0.0, right.mean() if right.size else 0.0)
            if dark[v0:v1, u0:u1].mean() > 0.25 and sides > 0.4:
                rings[rows, cols] = True
            else:
                box_pixels.append((rows, cols))
        outline = np.zeros(red.shape, bool)
        if not box_pixels:
            return None, rings, outline
        # The box is the largest such blob and whatever red lies within a box's length of it.
        rows, cols = box_pixels[0]
        anchor = np.array([cols.mean(), rows.mean()])
        top = self.camera.back_project(anchor + 0.5, prior.BOX_TOP)[0]
        if not np.all(np.isfinite(top)):
            return None, rings, outline  # above a badly fitted camera's horizon: no box there
        reach = 0.6 * self.camera.focal * 0.1 / max(self.camera.distance([top])[0], 1e-3)
        keep = [
            (r, c)
            for r, c in box_pixels
            if np.hypot(c.mean() - anchor[0], r.mean() - anchor[1]) < reach
        ]
        rows = np.concatenate([r for r, _ in keep])
        cols = np.concatenate([c for _, c in keep])
        if self._plane_area(rows, cols, prior.BOX_TOP) < 0.0012:
            return None, rings, outline
        hull = cv2.convexHull(np.stack([cols, rows], axis=1).astype(np.int32))
        filled = np.zeros(red.shape, np.uint8)
        cv2.fillConvexPoly(filled, hull, 1)
        outline = cv2.dilate(filled, np.ones((3, 3), np.uint8)) > 0
        frows, fcols = np.nonzero(filled)
        return self._blob(frows, fcols, BOX_CENTROID_HEIGHT, robot), rings, outline

    def _find_stove(self, dark, rings, robot) -> Blob | None:
        """The dark glass that holds the red rings (the rings may cut it in pieces: all
        pieces they touch); its centre from the glass's near edge and its two sides."""
        if not rings.any():
            return None
        grown = cv2.dilate(rings.astype(np.uint8), np.ones((3, 3), np.uint8), iterations=2) > 0
        pieces = [(r, c) for r, c in self._components(dark & ~robot, 10) if grown[r, c].any()]
        if not pieces:
            return None
        rows = np.concatenate([r for r, _ in pieces] + [np.nonzero(rings)[0]])
        cols = np.concatenate([c for _, c in pieces] + [np.nonzero(rings)[1]])
        pts = self.camera.back_project(np.stack([cols + 0.5, rows + 0.5], 1), prior.STOVE_TOP)
        x_near = np.nanpercentile(pts[:, 0], 98)
        y_lo, y_hi = np.nanpercentile(pts[:, 1], [2, 98])
        center = np.array([x_near - prior.STOVE_GLASS_HALF[0], (y_lo + y_hi) / 2, prior.STOVE_TOP])
        blob = self._blob(rows, cols, prior.STOVE_TOP, robot)
        blob.world = center
        blob.uv = self.camera.project([center])[0]
        return blob

    def _find_cabinet(self, wood, v, robot) -> CabinetDetection | None:
        """The cabinet: the largest wood blob. Its centre comes from its top face (the lit,
        brighter wood), back-projected onto the top's height and fitted, in the cabinet's
        usual orientation, from the back edge (the open drawer extends the front) and the
        two sides; how far the wood reaches past the front is the drawer's opening."""
        comps = self._components(wood & ~robot, 200)
        if not comps:
            return None
        rows, cols = comps[0]
        blob = self._blob(rows, cols, prior.CABINET_TOP, robot)
        values = v[rows, cols].astype(float)
        lo, hi = np.percentile(values, [10, 90])
        lit = values > (lo + hi) / 2
        if lit.sum() < 20 * self._scale**2 or hi - lo < 40:
            return CabinetDetection(**vars(blob))
        uv = np.stack([cols[lit] + 0.5, rows[lit] + 0.5], axis=1)
        pts = self.camera.back_project(uv, prior.CABINET_TOP)[:, :2]
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        if len(pts) < 20 * self._scale**2:  # a camera that sees the top above its horizon
            return CabinetDetection(**vars(blob))
        c, s = np.cos(prior.CABINET_YAW), np.sin(prior.CABINET_YAW)
        axes = np.array([[c, -s], [s, c]])  # columns: the cabinet's local x (front) and y
        local = pts @ axes
        back, front = np.percentile(local[:, 0], [1, 99])
        left, right = np.percentile(local[:, 1], [1, 99])
        centre_local = np.array([back + prior.CABINET_HALF[0], (left + right) / 2])
        opening = float(np.clip(front - back - 2 * prior.CABINET_HALF[0], 0.0, None))
        world = np.array([*(axes @ centre_local), prior.CABINET_TOP])
        return CabinetDetection(**{**vars(blob), "world": world}, drawer_opening=opening)

    def _find_plate(self, white, robot) -> Blob | None:
        """The plate: the white blob whose area on the table is nearest a plate's."""
        opened = cv2.morphologyEx(white.astype(np.uint8), cv2.MORPH_OPEN, self._open_kernel) > 0
        expected = np.pi * prior.PLATE_RADIUS**2
        best = None
        for rows, cols in self._components(opened & ~robot, 8):
            ratio = self._plane_area(rows, cols, prior.PLATE_TOP) / expected
            if 0.35 < ratio < 2.0 and (best is None or abs(np.log(ratio)) < best[0]):
                best = (abs(np.log(ratio)), rows, cols)
        if best is None:
            return None
        plate = self._blob(*best[1:], PLATE_CENTROID_HEIGHT, robot)
        plate.world = plate.world - PLATE_BIAS
        return plate

    def _find_ramekin(self, grey, robot) -> Blob | None:
        """The ramekin: the largest grey-to-white blob (its wall and rim) of ramekin size, or
        the part of its wall that a bowl standing on it leaves in view."""
        opened = cv2.morphologyEx(grey.astype(np.uint8), cv2.MORPH_OPEN, self._open_kernel) > 0
        expected = np.pi * prior.RAMEKIN_RADIUS**2
        for rows, cols in self._components(opened, 20):
            ratio = self._plane_area(rows, cols, prior.RAMEKIN_TOP) / expected
            if 0.15 < ratio < 2.5:
                return self._blob(rows, cols, RAMEKIN_CENTROID_HEIGHT, robot)
        return None

    def _grown(self, blob: Blob, pixels: int) -> np.ndarray:
        """A mask of the blob's bounding box grown by ``pixels`` (at 256 px)."""
        pad = max(1, round(pixels * self._scale))
        u0, v0, u1, v1 = blob.bbox
        mask = np.zeros((self.size, self.size), bool)
        mask[max(0, v0 - pad) : v1 + pad, max(0, u0 - pad) : u1 + pad] = True
        return mask

    def _find_bowls(self, dark, core, robot, stove: Blob | None) -> list[BowlDetection]:
        bowls = []
        min_core = 8 * self._scale**2
        visible = dark & ~robot
        # A bowl's inner highlight can split its silhouette in two: label the mask grown
        # sideways (separate bowls stand at least 3 cm apart), keep the original pixels.
        grown = cv2.dilate(visible.astype(np.uint8), self._bridge_kernel) > 0
        for rows, cols in self._components(grown, 60):
            inside = visible[rows, cols]
            rows, cols = rows[inside], cols[inside]
            if len(rows) < 60 * self._scale**2:
                continue
            n_core = core[rows, cols].sum()
            if n_core < min_core:
                continue
            on_glass = stove is not None and _same_region(rows, cols, stove)
            if on_glass:
                # The glass is as dark as a bowl's outside: only the core pixels are the bowl.
                sub = np.zeros(dark.shape, np.uint8)
                sub[rows, cols] = core[rows, cols]
                sub = cv2.dilate(sub, np.ones((3, 3), np.uint8))
                for crows, ccols in self._components(sub > 0, 20):
                    blob = self._blob(crows, ccols, prior.STOVE_TOP, robot)
                    bowls.append(self._bowl(blob, core_only=True))
            else:
                blob = self._blob(rows, cols, prior.TABLE_Z, robot)
                bowls.append(self._bowl(blob, core_only=False))
        return bowls

    def _bowl(self, blob: Blob, core_only: bool) -> BowlDetection:
        positions = {}
        for support, z in prior.SUPPORT_HEIGHTS.items():
            if core_only:
                lift = prior.BOWL_CORE_HEIGHT
            elif support == "drawer":
                lift = prior.BOWL_DRAWER_HEIGHT
            else:
                lift = prior.BOWL_SILHOUETTE_HEIGHT
            p = self.camera.back_project(blob.uv, z + lift)[0]
            positions[support] = np.array([p[0], p[1], z])
        distance = self._bowl_distance(blob)
        bowl = BowlDetection(**vars(blob), positions=positions, from_core=core_only)
        bowl.distance = float(distance)
        bowl.support = "flat_stove" if core_only else "table"
        bowl.world = positions[bowl.support]
        return bowl

    def _bowl_distance(self, blob: Blob) -> float:
        """Distance to the camera from the bowl's apparent size: its width, or its height where
        the image's left or right edge cuts it; occlusion only shrinks a blob, so the nearer
        of the two is kept."""
        u0, v0, u1, v1 = blob.bbox
        scale = self.camera.focal * 2 * prior.BOWL_RIM_RADIUS
        by_width = _WIDTH_DISTANCE * scale / blob.width
        by_height = _HEIGHT_DISTANCE * scale / max(v1 - v0, 1)
        if u0 == 0 or u1 == self.size:
            return float(by_height)
        if v0 == 0 or v1 == self.size:
            return float(by_width)
        return float(min(by_width, by_height))

    def _judge_support(self, bowl: BowlDetection, red, wood, white) -> None:
        """What the bowl stands on, from the colours right under it in the image and, between
        the cabinet's top and its drawer, from its apparent size."""
        if bowl.from_core:
            return
        u0, v0, u1, v1 = bowl.bbox
        band = max(2, round(5 * self._scale))
        quarter = (u1 - u0) // 4
        cols = slice(u0 + quarter, max(u0 + quarter + 1, u1 - quarter))
        rows = slice(v1, min(self.size, v1 + band))
        if rows.start >= rows.stop:
            return
        votes = {
            "cookie_box": red[rows, cols].mean(),
            "wood": wood[rows, cols].mean(),
            "ramekin": white[rows, cols].mean(),
        }
        kind, share = max(votes.items(), key=lambda kv: kv[1])
        if share < 0.3:
            return
        if kind == "wood":
            # The cabinet's top is nearer the camera than its drawer's floor.
            d_top = self.camera.distance([bowl.positions["wooden_cabinet"]])[0]
            d_drawer = self.camera.distance([bowl.positions["drawer"]])[0]
            kind = (
                "wooden_cabinet"
                if abs(bowl.distance - d_top) < abs(bowl.distance - d_drawer)
                else "drawer"
            )
        bowl.support = kind
        bowl.world = bowl.positions[kind]


def _same_region(rows, cols, blob: Blob) -> bool:
    u0, v0, u1, v1 = blob.bbox
    inside = (cols >= u0) & (cols < u1) & (rows >= v0) & (rows < v1)
    return bool(inside.mean() > 0.5)


def _jaw_axis(robot_state) -> np.ndarray:
    """World direction of the fingers' closing axis (the grip site's x axis), from the
    axis-angle orientation in ``robot_state[3:6]``."""
    rotvec = np.asarray(robot_state[3:6], dtype=float)
    rotation, _ = cv2.Rodrigues(rotvec)
    axis = rotation[:, 0].copy()
    axis[2] = 0.0
    n = np.linalg.norm(axis)
    return axis / n if n > 1e-9 else np.array([0.0, 1.0, 0.0])
