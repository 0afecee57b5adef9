"""Low-poly visual meshes: what ``visual_quality="fast"`` draws instead of robosuite's own.

Without a GPU, MuJoCo renders through software EGL (Mesa's llvmpipe), which is bound by
triangles rather than pixels: robosuite's Panda arm, gripper and robot mount carry about
170,000 visual faces, most of a 256 px frame's cost. :func:`fast_visual_xml` rewrites an MJCF
document so that every heavy mesh drawn only for looks (geoms with ``contype="0"
conaffinity="0" group="1"`` in a body with its own ``<inertial>``) points at a simplified copy
made by quadric decimation (``fast-simplification``). The physics cannot change: collision
meshes, and meshes that any other geom uses, are left alone; a visual geom contributes nothing
to contacts, and nothing to mass because its body's inertia is given explicitly. The geoms
keep their names, materials and poses, so the picture stays the same one, drawn with fewer
triangles (``docs/visual_quality.png`` compares the first frames of the ten tasks).

Simplified meshes are cached, one OBJ file per source mesh and face budget, keyed by the
SHA-256 of the source file's bytes (:func:`cache_dir`): ``$VLASCOPE_CACHE_DIR/meshes``, else
``$XDG_CACHE_HOME/vlascope-gym/meshes``, else ``~/.cache/vlascope-gym/meshes``. The first
env built on a machine makes them (a few seconds); files are written to a temporary name and
renamed, so parallel workers never read a half-written mesh.

Example:
    >>> from vlascope_gym.envs.meshes import target_faces
    >>> target_faces(12_516), target_faces(300)
    (3129, 300)
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

__all__ = [
    "VISUAL_QUALITIES",
    "MIN_FACES",
    "FACE_FRACTION",
    "cache_dir",
    "check_visual_quality",
    "fast_visual_xml",
    "simplified_mesh",
    "target_faces",
]

VISUAL_QUALITIES = ("fast", "full")
"""``"fast"``: low-poly visual meshes (the default); ``"full"``: robosuite's own meshes."""

MIN_FACES = 400
"""Meshes with at most this many faces are drawn as they are."""

FACE_FRACTION = 0.25
"""A heavy mesh keeps this fraction of its faces (never fewer than :data:`MIN_FACES`)."""

# Bumped when the simplification or the file format changes, so stale cache entries are
# never read.
_CACHE_VERSION = 2


def check_visual_quality(visual_quality) -> str:
    """Validate a ``visual_quality`` argument; the error names the choices."""
    if not isinstance(visual_quality, str) or visual_quality not in VISUAL_QUALITIES:
        raise ValueError(
            f"visual_quality must be one of {list(VISUAL_QUALITIES)} ('fast': low-poly visual "
            f"meshes, same physics; 'full': robosuite's original meshes); got {visual_quality!r}"
        )
    return visual_quality


def target_faces(faces: int) -> int:
    """How many faces the fast copy of a ``faces``-face mesh keeps."""
    if faces <= MIN_FACES:
        return int(faces)
    return max(MIN_FACES, int(faces * FACE_FRACTION))


def cache_dir() -> Path:
    """Where simplified meshes are kept (created on first use)."""
    root = os.environ.get("VLASCOPE_CACHE_DIR")
    if root:
        base = Path(root)
    else:
        xdg = os.environ.get("XDG_CACHE_HOME")
        base = (Path(xdg) if xdg else Path.home() / ".cache") / "vlascope-gym"
    return base / "meshes"


def _load(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and faces of a mesh file, with vertices at the same position merged.

    OBJ files split a vertex wherever its normal or texture coordinate changes, and STL files
    give every triangle its own three: a decimator would see a soup of disconnected triangles
    and could only drop them (holes), so the surface is first stitched by position.
    """
    import trimesh

    mesh = trimesh.load(str(path), force="mesh", process=False)
    vertices, index = np.unique(
        np.round(np.asarray(mesh.vertices, dtype=np.float64), 9), axis=0, return_inverse=True
    )
    faces = index.reshape(-1)[np.asarray(mesh.faces, dtype=np.int64)]
    keep = (
        (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    )
    return vertices, faces[keep]


def _write_obj(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    lines = [f"v {x:.7g} {y:.7g} {z:.7g}" for x, y, z in vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write("\n".join(lines) + "\n")
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def simplified_mesh(source: str | os.PathLike, directory: Path | None = None) -> Path | None:
    """The low-poly copy of a mesh file (OBJ or STL), made and cached on first use; None when
    the mesh is light enough to draw as it is."""
    import fast_simplification

    source = Path(source)
    data = source.read_bytes()
    digest = hashlib.sha256(data).hexdigest()[:24]
    directory = cache_dir() if directory is None else directory
    directory.mkdir(parents=True, exist_ok=True)
    marker = directory / f"{digest}-{MIN_FACES}-v{_CACHE_VERSION}.light"
    if marker.exists():
        return None
    vertices, faces = _load(source)
    target = target_faces(len(faces))
    if target >= len(faces):
        marker.touch()
        return None
    out = directory / f"{digest}-{target}-v{_CACHE_VERSION}.obj"
    if not out.exists():
        low_v, low_f = fast_simplification.simplify(
            vertices.astype(np.float32), faces.astype(np.int32), 1.0 - target / len(faces)
        )
        _write_obj(out, np.asarray(low_v), np.asarray(low_f))
    return out


def _visual_only_meshes(root: ET.Element) -> set[str]:
    """Names of meshes used only by visual geoms whose bodies have explicit inertia."""
    visual, other = set(), set()

    def walk(body: ET.Element, has_inertial: bool) -> None:
        for child in body:
            if child.tag == "body":
                walk(child, child.find("inertial") is not None)
            elif child.tag == "geom" and child.get("mesh"):
                is_visual = (
                    child.get("contype") == "0"
                    and child.get("conaffinity") == "0"
                    and child.get("group") == "1"
                    and child.get("class") is None  # a class could carry other settings
                    and has_inertial
                )
                (visual if is_visual else other).add(child.get("mesh"))

    for worldbody in root.iter("worldbody"):
        walk(worldbody, False)
    return visual - other


def fast_visual_xml(xml: str, directory: Path | None = None) -> str:
    """An MJCF document with its heavy visual-only meshes replaced by low-poly copies.

    Only ``<mesh file=...>`` entries change; a mesh whose file is missing, relative to a
    ``meshdir`` or scaled by a ``class`` is left as it is.
    """
    root = ET.fromstring(xml)
    names = _visual_only_meshes(root)
    changed = False
    for mesh in root.iter("mesh"):
        file = mesh.get("file")
        if mesh.get("name") not in names or not file or mesh.get("class") is not None:
            continue
        if not os.path.isabs(file) or not os.path.isfile(file):
            continue
        low = simplified_mesh(file, directory)
        if low is not None:
            mesh.set("file", str(low))
            changed = True
    return ET.tostring(root, encoding="unicode") if changed else xml
