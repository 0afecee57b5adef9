"""The LIBERO-Spatial scene's objects, built from robosuite's own primitives.

LIBERO's meshes are not on the package index, so every object here is a robosuite
:class:`~robosuite.models.objects.CompositeObject` (boxes and cylinders in one body) or a
:class:`~robosuite.models.objects.CompositeBodyObject` (several bodies joined by joints), with
robosuite's own textures. Sizes are chosen so that LIBERO's placement regions (which sit only
0.11-0.15 m apart) hold the objects without overlap: a 9 cm bowl, an 11 cm plate, a 7 cm
ramekin. Each object's body origin is the centre of its bounding box (robosuite's convention);
``bottom_offset`` / ``top_offset`` give the faces.

Collision shapes follow what the tasks need: the bowl is really hollow (one finger goes inside,
one outside, around a vertical lip at least 15 mm tall, since a slanted rim swings between the
vertical finger pads and slips), the plate is a disc with a low raised rim, the ramekin's
collision shape is a solid cylinder (a bowl is stacked on it, nothing is put into it; its visual
shape is a cup), the drawer is an open tray on a slide joint.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np
from robosuite.models.objects import CompositeBodyObject, CompositeObject
from robosuite.utils.mjcf_utils import CustomMaterial, array_to_string

__all__ = [
    "BlackBowl",
    "Plate",
    "Ramekin",
    "CookieBox",
    "WoodenCabinet",
    "FlatStove",
    "BOWL_RIM_RADIUS",
    "BOWL_HEIGHT",
]

BOWL_RIM_RADIUS = 0.045
BOWL_HEIGHT = 0.045
BOWL_BASE_RADIUS = 0.026
BOWL_LIP_HEIGHT = 0.016
BOWL_WALL = 0.004


def _quat_z(theta: float) -> np.ndarray:
    return np.array([np.cos(theta / 2), 0.0, 0.0, np.sin(theta / 2)])


def _quat_y(phi: float) -> np.ndarray:
    return np.array([np.cos(phi / 2), 0.0, np.sin(phi / 2), 0.0])


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


def _material(texture: str, name: str, repeat: str = "1 1", specular: float = 0.2, **mat):
    """A robosuite texture as a material (``texture`` is one of robosuite's ``ALL_TEXTURES``)."""
    mat_attrib = {"texrepeat": repeat, "specular": str(specular), "shininess": "0.2", **mat}
    return CustomMaterial(
        texture=texture,
        tex_name=f"{name}_tex",
        mat_name=f"{name}_mat",
        tex_attrib={"type": "cube"},
        mat_attrib=mat_attrib,
    )


@dataclass
class _Geoms:
    """Accumulates geoms (centre-relative) in the argument layout ``CompositeObject`` takes."""

    geom_types: list = field(default_factory=list)
    geom_sizes: list = field(default_factory=list)
    geom_locations: list = field(default_factory=list)
    geom_quats: list = field(default_factory=list)
    geom_names: list = field(default_factory=list)
    geom_rgbas: list = field(default_factory=list)
    geom_materials: list = field(default_factory=list)
    obj_types: list = field(default_factory=list)

    def add(self, kind, size, pos, name, quat=None, rgba=None, material=None, obj_type="all"):
        self.geom_types.append(kind)
        self.geom_sizes.append(list(size))
        self.geom_locations.append(list(pos))
        self.geom_quats.append(None if quat is None else list(quat))
        self.geom_names.append(name)
        self.geom_rgbas.append(rgba)
        self.geom_materials.append(material)
        self.obj_types.append(obj_type)

    def decal(self, kind, size, pos, name, rgba):
        """A visual-only geom (a label, a stripe, a knob): drawn, never in contact."""
        self.add(kind, size, pos, name, rgba=rgba, obj_type="visual")

    def ring(
        self,
        name,
        n,
        r_bottom,
        z_bottom,
        r_top,
        z_top,
        thickness,
        rgba=None,
        material=None,
        obj_type="all",
    ):
        """A ring of ``n`` flat boxes whose mid-surface runs from (r_bottom, z_bottom) to (r_top,
        z_top): a cylinder wall when the radii agree, a cone frustum (a bowl's flank) when not."""
        dr, dz = r_top - r_bottom, z_top - z_bottom
        length = float(np.hypot(dr, dz))
        tilt = float(np.arctan2(dr, dz))  # lean of the wall away from vertical, outward positive
        r_mid, z_mid = (r_bottom + r_top) / 2, (z_bottom + z_top) / 2
        # Segments overlap a little so the wall has no slits a fingertip could catch on.
        half_width = 1.08 * max(r_bottom, r_top) * np.tan(np.pi / n)
        for i in range(n):
            theta = 2 * np.pi * i / n
            quat = _quat_mul(_quat_z(theta), _quat_y(tilt))
            pos = [r_mid * np.cos(theta), r_mid * np.sin(theta), z_mid]
            self.add(
                "box",
                [thickness / 2, half_width, length / 2],
                pos,
                f"{name}{i}",
                quat=quat,
                rgba=rgba,
                material=material,
                obj_type=obj_type,
            )

    def composite_kwargs(self) -> dict:
        """The fields (named as ``CompositeObject``'s arguments), centre-relative."""
        kwargs = {f.name: getattr(self, f.name) for f in fields(self)}
        return {**kwargs, "locations_relative_to_center": True}


class BlackBowl(CompositeObject):
    """A black ceramic bowl, 9 cm across and 4.5 cm tall, graspable at its rim.

    A base disc, a slanted flank and a vertical lip ``BOWL_LIP_HEIGHT`` (16 mm) tall, each a ring
    of 16 thin boxes. The vertical lip is what the gripper closes on.
    """

    def __init__(self, name: str):
        h = BOWL_HEIGHT / 2  # the geoms are laid out around the bounding-box centre
        rgba = [0.06, 0.06, 0.065, 1.0]
        g = _Geoms()
        g.add("cylinder", [BOWL_BASE_RADIUS, 0.003], [0, 0, -h + 0.003], "base", rgba=rgba)
        lip_bottom = BOWL_HEIGHT - BOWL_LIP_HEIGHT
        r_lip = BOWL_RIM_RADIUS - BOWL_WALL / 2
        g.ring("flank", 16, BOWL_BASE_RADIUS - 0.002, -h + 0.001, r_lip, -h + lip_bottom, BOWL_WALL)
        g.ring("lip", 16, r_lip, -h + lip_bottom - 0.002, r_lip, h, BOWL_WALL)
        g.geom_rgbas = [rgba] * len(g.geom_types)
        super().__init__(
            name=name,
            total_size=[BOWL_RIM_RADIUS, BOWL_RIM_RADIUS, h],
            density=1200.0,
            solref=(0.01, 1.0),
            **g.composite_kwargs(),
        )


class Plate(CompositeObject):
    """A white plate 11 cm across: a flat disc (where a bowl rests) and a low raised rim."""

    RADIUS = 0.055
    FLAT_RADIUS = 0.04

    def __init__(self, name: str):
        height = 0.014
        h = height / 2
        rgba = [0.94, 0.94, 0.92, 1.0]
        g = _Geoms()
        g.add("cylinder", [self.FLAT_RADIUS + 0.004, 0.003], [0, 0, -h + 0.003], "disc", rgba=rgba)
        g.ring("rim", 20, self.FLAT_RADIUS, -h + 0.003, self.RADIUS - 0.002, h - 0.002, 0.004)
        g.geom_rgbas = [rgba] * len(g.geom_types)
        super().__init__(
            name=name,
            total_size=[self.RADIUS, self.RADIUS, h],
            density=1500.0,
            **g.composite_kwargs(),
        )


class Ramekin(CompositeObject):
    """A glazed porcelain ramekin, 7 cm across and 4 cm tall.

    Its collision shape is a solid cylinder (objects are stacked on it, never put in it); it is
    drawn as a cup: a white wall, a thin rim and a shaded inside.
    """

    RADIUS = 0.035
    HEIGHT = 0.04

    def __init__(self, name: str):
        h = self.HEIGHT / 2
        white = [0.95, 0.95, 0.93, 1.0]
        g = _Geoms()
        g.add("cylinder", [self.RADIUS, h], [0, 0, 0], "body", obj_type="collision")
        g.add("cylinder", [self.RADIUS, h - 0.0005], [0, 0, -0.0005], "wall", rgba=white)
        g.decal(
            "cylinder",
            [self.RADIUS - 0.006, 0.0005],
            [0, 0, h - 0.0005],
            "inside",
            rgba=[0.78, 0.77, 0.74, 1.0],
        )
        g.obj_types[1] = "visual"
        super().__init__(
            name=name,
            total_size=[self.RADIUS, self.RADIUS, h],
            density=1000.0,
            **g.composite_kwargs(),
        )


class CookieBox(CompositeObject):
    """A cookie box lying flat, 6 x 10 x 4 cm, printed red with a cream label."""

    HALF_SIZE = (0.03, 0.05, 0.02)

    def __init__(self, name: str):
        hx, hy, hz = self.HALF_SIZE
        g = _Geoms()
        g.add("box", [hx, hy, hz], [0, 0, 0], "box", rgba=[0.72, 0.12, 0.08, 1.0])
        # Printed label and stripes on the top face; visual only.
        g.decal(
            "box", [hx * 0.75, hy * 0.55, 0.0005], [0, 0, hz], "label", rgba=[0.96, 0.86, 0.62, 1]
        )
        for i, y in enumerate((-0.8 * hy, 0.8 * hy)):
            g.decal(
                "box", [hx, 0.004, 0.0006], [0, y, hz], f"stripe{i}", rgba=[0.35, 0.18, 0.08, 1]
            )
        super().__init__(
            name=name,
            total_size=[hx, hy, hz],
            density=300.0,
            **g.composite_kwargs(),
        )


class FlatStove(CompositeObject):
    """A flat single-zone stove (a hob), fixed to the table: 16 x 22 x 2.5 cm.

    The cook zone is the burner ring at the centre of the top face (``COOK_REGION`` in the
    object's frame); the knobs sit on the front (local -x) edge, facing the robot.
    """

    HALF_SIZE = (0.08, 0.11, 0.0125)
    COOK_REGION = (0.01, 0.0)

    def __init__(self, name: str):
        hx, hy, hz = self.HALF_SIZE
        steel = _material("SteelBrushed", "stove_steel", specular=0.5)
        g = _Geoms()
        g.add("box", [hx, hy, hz], [0, 0, 0], "base", material=steel.name, rgba=[0.5, 0.5, 0.52, 1])
        g.decal(
            "box", [hx - 0.006, hy - 0.006, 0.001], [0, 0, hz], "glass", rgba=[0.05, 0.05, 0.06, 1]
        )
        cx, cy = self.COOK_REGION
        for i, (r, rgba) in enumerate(
            (
                (0.055, [0.55, 0.08, 0.05, 1]),
                (0.047, [0.08, 0.07, 0.07, 1]),
                (0.03, [0.5, 0.07, 0.05, 1]),
                (0.022, [0.08, 0.07, 0.07, 1]),
            )
        ):
            g.decal(
                "cylinder", [r, 0.0006], [cx, cy, hz + 0.0015 + 0.0002 * i], f"ring{i}", rgba=rgba
            )
        for i, y in enumerate((-0.07, 0.07)):
            g.decal(
                "cylinder",
                [0.009, 0.004],
                [-hx + 0.016, y, hz + 0.004],
                f"knob{i}",
                rgba=[0.8, 0.8, 0.82, 1],
            )
        super().__init__(
            name=name,
            total_size=[hx, hy, hz],
            joints=None,
            **g.composite_kwargs(),
        )
        self.append_material(steel)


class _Panels(CompositeObject):
    """One rigid body made of wooden boxes (a cabinet carcass, a drawer)."""

    def __init__(self, name, total_size, boxes, material, joints=None):
        g = _Geoms()
        for box_name, half, pos, *rest in boxes:
            rgba = rest[0] if rest else None
            obj_type = rest[1] if len(rest) > 1 else "all"
            mat = None if rgba is not None else material.name
            g.add("box", half, pos, box_name, rgba=rgba, material=mat, obj_type=obj_type)
        super().__init__(
            name=name,
            total_size=total_size,
            joints=joints,
            density=500.0,
            **g.composite_kwargs(),
        )
        self.append_material(material)


class WoodenCabinet(CompositeBodyObject):
    """A wooden cabinet with three drawers; the top one opens (a slide joint).

    The cabinet's front faces its local +x axis and the top drawer slides out along it, up to
    ``DRAWER_TRAVEL``. The body origin is the centre of the closed cabinet's bounding box.
    Important frames, all in the cabinet body's frame: the top face (``TOP_Z``) and the top
    drawer's floor (site ``<name>_drawer_floor`` on the drawer body).

    The drawer is wide enough that a 9 cm bowl in it keeps 5 cm between its rim and each side
    wall, and its tray walls (``TRAY_WALL``) are lower than the bowl: the open fingers'
    collision shapes stick out 2 cm past the pads a little above the fingertips, so a tighter or
    deeper tray catches them.
    """

    HALF_SIZE = (0.10, 0.13, 0.13)
    DRAWER_TRAVEL = 0.18
    DRAWER_OPEN = 0.17
    WALL = 0.012
    DRAWER_HALF = (0.088, 0.114, 0.034)  # the top drawer's tray, outside dimensions
    TRAY_WALL = 0.042  # height of the tray's side and back walls (its front panel is taller)

    def __init__(self, name: str):
        hx, hy, hz = self.HALF_SIZE
        w = self.WALL
        wood = _material("WoodLight", "wood", repeat="2 2", specular=0.1)
        dark = [0.35, 0.22, 0.12, 1]
        # Carcass: sides, back, top, bottom, two shelves between the drawers, and the two lower
        # drawer fronts (closed, part of the carcass).
        top_drawer_h = 2 * self.DRAWER_HALF[2] + 0.012
        shelf_z = hz - w - top_drawer_h - w / 2
        lower_h = (shelf_z - w / 2 - (-hz + w)) / 2  # height of each lower drawer front
        boxes = [
            ("side_l", [hx, w / 2, hz], [0, hy - w / 2, 0]),
            ("side_r", [hx, w / 2, hz], [0, -hy + w / 2, 0]),
            ("back", [w / 2, hy - w, hz - w], [-hx + w / 2, 0, 0]),
            ("top", [hx, hy, w / 2], [0, 0, hz - w / 2]),
            ("bottom", [hx, hy - w, w / 2], [0, 0, -hz + w / 2]),
            ("shelf", [hx - w, hy - w, w / 2], [0.0, 0, shelf_z]),
        ]
        z = -hz + w
        for i in range(2):
            zc = z + lower_h / 2
            boxes.append(
                (f"front{i}", [w / 2, hy - w - 0.002, lower_h / 2 - 0.003], [hx - w / 2, 0, zc])
            )
            boxes.append((f"handle{i}", [0.008, 0.035, 0.006], [hx + 0.008, 0, zc], dark, "visual"))
            z += lower_h + (w if i == 0 else 0)
        boxes.append(("divider", [hx - w, hy - w, w / 2], [0, 0, -hz + w + lower_h + w / 2]))
        carcass = _Panels("carcass", [hx, hy, hz], boxes, wood)

        # Top drawer: an open tray and its front panel, centred on its own body.
        dx, dy, dz = self.DRAWER_HALF
        t = 0.006
        hw = self.TRAY_WALL / 2
        front_half = [w / 2, hy - w - 0.002, top_drawer_h / 2 - 0.003]
        drawer_boxes = [
            ("floor", [dx, dy, t / 2], [0, 0, -dz + t / 2]),
            ("wall_back", [t / 2, dy, hw], [-dx + t / 2, 0, -dz + hw]),
            ("wall_l", [dx, t / 2, hw], [0, dy - t / 2, -dz + hw]),
            ("wall_r", [dx, t / 2, hw], [0, -dy + t / 2, -dz + hw]),
            ("front", front_half, [dx + w / 2, 0, front_half[2] - dz]),
            ("handle", [0.008, 0.04, 0.006], [dx + w + 0.008, 0, front_half[2] - dz], dark),
        ]
        drawer = _Panels("drawer", [dx + w + 0.016, hy, dz], drawer_boxes, wood)
        # The tray's front panel sits flush with the carcass front when closed.
        drawer_pos = [hx - w - dx, 0.0, hz - w - 0.006 - dz]
        self.drawer_floor_z = drawer_pos[2] - dz + t  # in the cabinet's frame, drawer closed
        self.drawer_center_x = drawer_pos[0]
        slide = {
            "name": "drawer_slide",
            "type": "slide",
            "axis": "1 0 0",
            "limited": "true",
            "range": array_to_string([0.0, self.DRAWER_TRAVEL]),
            "damping": "20",
            "frictionloss": "2",
            "armature": "0.1",
        }
        super().__init__(
            name=name,
            objects=[carcass, drawer],
            object_locations=[[0, 0, 0], drawer_pos],
            object_quats=None,
            object_parents=None,
            joints=None,
            body_joints={drawer.root_body: [slide]},
            total_size=[hx, hy, hz],
        )
        self.drawer_body = drawer.root_body

    TOP_Z = HALF_SIZE[2]
