"""Offscreen rendering sized for the frame, and the GL backend's thread count.

MuJoCo reads its offscreen buffer size, multisampling and shadow map size from the compiled
model (``model.vis``) when a render context is created, and robosuite creates that context
while it builds the env; settings changed later only take effect in a new context. So
:func:`render_settings_xml` writes them into the MJCF document, before the model is compiled:
an offscreen buffer of the frame's size (MuJoCo's default is 640 x 480; robosuite enlarges it
if a bigger frame is ever asked for), robosuite's 4x multisampling kept, and a shadow map a few
times the frame's side instead of 4096 x 4096.

The GL backend is MuJoCo's ``MUJOCO_GL`` (``egl`` unless the caller set it, see
``vlascope_gym/__init__.py``); without a GPU, EGL is Mesa's llvmpipe, which rasterises on
``LP_NUM_THREADS`` threads (default: every core). :func:`set_gl_threads` gives each of
several worker processes its share of the cores, unless the user chose a number.

robosuite's render context draws, reads its pixels and frees its GL objects (buffers,
textures) in whichever GL context is current; with several envs in one process that is often
another env's: frames come out with another env's textures, and a context deleted in the wrong
one (an env dropped without ``close()`` and collected later is enough) spoils the other env's
frames from then on. :func:`render_in_own_context` makes robosuite's contexts switch to their
own GL context first.

Example:
    >>> from vlascope_gym.envs.rendering import shadow_size
    >>> shadow_size(256), shadow_size(64), shadow_size(2048)
    (1024, 256, 4096)
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET

__all__ = [
    "OFFSCREEN_SAMPLES",
    "render_in_own_context",
    "render_settings_xml",
    "scene_xml",
    "set_gl_threads",
    "shadow_size",
]

OFFSCREEN_SAMPLES = 4
"""Multisamples of the offscreen buffer: robosuite's 4x, which every stored frame and the
built-in bundle's training data were drawn with. It doubles the cost of a software-rasterised
frame (a fast 256 px frame: 71 against 28 ms of one core's time), but what replaces it was
measured to change what the scripted agent perceives (60 in-distribution first frames at
256 px, 10 tasks x 6 initial states, against ``"full"``):

- no anti-aliasing: edge pixels are all or nothing instead of blended, so dark silhouettes
  grow (bowls by 31 px of about 800 and 1 px in apparent width: their estimated positions move
  by 1.5 mm on average and up to 32 mm), a sub-pixel rim disappears and the stove's glass
  shows as an extra bowl in 13 of the 60; 95/100 in-distribution successes against 98/100,
  the three new failures all in task 5 (the bowl on the ramekin);
- drawing larger and averaging down to 256 (288-352 px; on one core a 384 x 256 frame took
  31 ms, a 512 px one 48 ms, against 28 ms for 256 px without anti-aliasing): the
  perception's biases vanish (0.6-0.8 mm), but the frames differ from ``"full"`` by 2.3-2.5
  grey levels per pixel (the textures are averaged too), against 0.7 with 4x.
"""


def shadow_size(frame_size: int) -> int:
    """The shadow map's side for a square frame: the power of two >= 4 x the frame's side,
    at least 256, at most MuJoCo's 4096 default."""
    side = 256
    while side < 4 * int(frame_size) and side < 4096:
        side *= 2
    return side


def render_settings_xml(xml: str, frame_size: int, visual_quality: str = "full") -> str:
    """The MJCF document with offscreen rendering sized for ``frame_size`` px frames.

    With ``visual_quality="fast"`` also: boxes drawn as 2 triangles a face instead of 32
    (``numquads``: the subdivision only refines per-vertex lighting, invisible on flat faces
    lit by directional lights, and the scene's 118 boxes cost a third of a frame), and no
    reflections (MuJoCo draws the whole scene a second time, mirrored, for a reflective plane:
    robosuite's floor, reflectance 0.01, out of the agentview camera's sight behind the table;
    measured: 40 % of a fast frame, 0.013 grey levels of difference).
    """
    root = ET.fromstring(xml)
    visual = root.find("visual")
    if visual is None:
        visual = ET.SubElement(root, "visual")
    quality = visual.find("quality")
    if quality is None:
        quality = ET.SubElement(visual, "quality")
    glob = visual.find("global")
    if glob is None:
        glob = ET.SubElement(visual, "global")
    quality.set("offsamples", str(OFFSCREEN_SAMPLES))
    quality.set("shadowsize", str(shadow_size(frame_size)))
    if visual_quality == "fast":
        quality.set("numquads", "1")
        for material in root.iter("material"):
            if material.get("reflectance") not in (None, "0"):
                material.set("reflectance", "0")
    glob.set("offwidth", str(int(frame_size)))
    glob.set("offheight", str(int(frame_size)))
    return ET.tostring(root, encoding="unicode")


def scene_xml(xml: str, visual_quality: str, frame_size: int) -> str:
    """The MJCF document as the env compiles it: rendering sized for ``frame_size`` px frames,
    and with ``visual_quality="fast"`` the low-poly visual meshes of
    :func:`vlascope_gym.envs.meshes.fast_visual_xml`."""
    from vlascope_gym.envs.meshes import check_visual_quality, fast_visual_xml

    check_visual_quality(visual_quality)
    xml = render_settings_xml(xml, frame_size, visual_quality)
    return fast_visual_xml(xml) if visual_quality == "fast" else xml


def set_gl_threads(workers: int) -> int | None:
    """Give llvmpipe ``cores // workers`` threads (at least 1) in this process and the ones it
    starts, unless ``LP_NUM_THREADS`` is set already; returns the number set, or None.

    Call it before the process creates its first GL context (llvmpipe reads the variable
    once): with ``--workers 2`` on two cores, two workers of two threads each would
    oversubscribe the machine.
    """
    if "LP_NUM_THREADS" in os.environ:
        return None
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cores = os.cpu_count() or 1
    threads = max(1, cores // max(1, int(workers)))
    os.environ["LP_NUM_THREADS"] = str(threads)
    return threads


def render_in_own_context() -> None:
    """Make every robosuite render context draw, read its pixels and free its GL objects in its
    own GL context, not in whichever one is current (robosuite's ``MjRenderContext`` makes
    its context current only when it is created and when it uploads a texture).

    Measured without it, with two envs in one process:

    - a robosuite Stack's 64 px observation, rendered again after a robosuite Lift was made
      in the same process (so Lift's context was current), came out 1.3 grey levels per
      pixel away from the same state's frame before, with another env's textures; in CI the
      same kind of mix-up took a test's blurred frame to within 0.3 grey levels of the clean
      one;
    - a 64 px LIBERO-Spatial env dropped unclosed while a second env's context was current,
      then collected, left the second env's frames 117 grey levels per pixel away from what
      it drew before, for the rest of its life; a robosuite Lift dropped the same way, 150.
      A hard reset of a robosuite env deletes its context too, and old contexts can outlive
      their env in reference cycles.

    So the fix is on the class: ``render``, ``read_pixels`` and ``__del__`` make the context
    current first (about 7 us, against 30 ms or more for a frame), then do what they did. The
    project's envs and every robosuite env a shift wraps call this (once per process; again
    is free); call it yourself before making plain robosuite envs.
    """
    from robosuite.utils.binding_utils import MjRenderContext

    if getattr(MjRenderContext, "renders_in_own_context", False):
        return

    def in_own_context(method, quiet: bool = False):
        def guarded(self, *args, **kwargs):
            gl_ctx = getattr(self, "gl_ctx", None)
            if gl_ctx is not None:
                try:
                    gl_ctx.make_current()
                except Exception:
                    # At interpreter exit the GL library may be gone already; freeing then
                    # must not raise, drawing must.
                    if not quiet:
                        raise
            return method(self, *args, **kwargs)

        guarded.__name__, guarded.__doc__ = method.__name__, method.__doc__
        guarded.__wrapped__ = method
        return guarded

    MjRenderContext.render = in_own_context(MjRenderContext.render)
    MjRenderContext.read_pixels = in_own_context(MjRenderContext.read_pixels)
    MjRenderContext.__del__ = in_own_context(MjRenderContext.__del__, quiet=True)
    MjRenderContext.renders_in_own_context = True
