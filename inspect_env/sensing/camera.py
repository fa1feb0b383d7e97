"""The D405 depth camera in MuJoCo: the matching camera, clip planes and a lazy depth renderer.

Frames and units: images are ``(H, W)`` arrays indexed ``[v, u]``; pixel ``(u, v) = (0, 0)`` is
the *centre* of the top-left pixel (the RealSense convention), so a centred principal point is
``((W - 1) / 2, (H - 1) / 2)``. Depth is metres, planar z along the optical axis of the ``cam``
frame (x right, y down, z forward), exactly what a RealSense z16 frame holds times its depth
scale; 0 means "no data". MuJoCo cameras look along their -z with y up; ``R_OPT_MJCAM`` in
:mod:`inspect_env.core.frames` converts.

MuJoCo's depth output, checked: ``mujoco.Renderer`` (classic backend) reads the reversed-Z
float depth buffer and inverts the perspective projection with ``znear``/``zfar`` =
``model.vis.map.{znear, zfar} * model.stat.extent``. The result is the eye-space z of each
pixel centre, i.e. planar z in metres, not ray length (``tests/test_camera.py`` renders tilted
planes and compares with the analytic planar z). Pixels that see no geometry come back as
``zfar``; :class:`DepthRenderer` turns them into 0, the RealSense "no data" value.

Precision (``tests/test_camera.py``; 424x240, planes frontal and tilted 40 deg at 0.07-0.5 m):
MuJoCo's offscreen buffer is reversed-Z 32-bit float, so the render error is only rounding,
max 4.4e-7 m (rms 5e-8 m), with our clip planes (znear 5 mm, zfar 2 m) and with MuJoCo's
defaults (0.01 / 50 x extent 2 m) alike. The sensor noise it then receives is 5.1e-5 m at
0.07 m and 2.6e-3 m at 0.5 m, the depth unit 1e-4 m: the render sits >= 100x below. Even a GL
without clip control (24-bit fixed depth, standard Z) would give <= Z^2 2^-24 / znear = 3e-6 m
at 0.5 m with these clip planes. The scene builder must call :func:`set_depth_clip` (defaults
``DEPTH_ZNEAR_M``, ``DEPTH_ZFAR_M``): znear below every D405 min-Z, so a surface the camera
nearly touches reads "too close" (0) rather than being clipped away, and zfar beyond the noise
model's far limit. MuJoCo stores both relative to ``model.stat.extent``: call it after
anything that changes the extent.

Intrinsics are in :mod:`inspect_env.core.intrinsics`; the error model in
:mod:`inspect_env.sensing.depth_noise`.
"""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np
from numpy.typing import NDArray

from inspect_env.core.constants import CAMERA_NAME
from inspect_env.core.errors import ConfigError, PerceptionError
from inspect_env.core.gl import rendering_problem
from inspect_env.core.intrinsics import Intrinsics

DEPTH_ZNEAR_M = 0.005  # below every D405 min-Z (40 mm at 424x240)
DEPTH_ZFAR_M = 2.0  # above the noise model's far limit (1 m); background reads as 0
# MuJoCo render passes a depth frame does not need (DepthRenderer turns them off)
DEPTH_UNUSED_RENDER_FLAGS = (
    "mjRND_SHADOW",
    "mjRND_REFLECTION",
    "mjRND_SKYBOX",
    "mjRND_FOG",
    "mjRND_HAZE",
)


def fovy_deg(intrinsics: Intrinsics) -> float:
    """MuJoCo camera ``fovy`` [deg] whose rendered image has focal length ``intrinsics.fy``.

    MuJoCo spans the viewport height with ``2 * tan(fovy / 2)`` at unit depth and centres
    the principal point, so ``fy = (H / 2) / tan(fovy / 2)``. Pixels are square, so this
    matches ``fx`` only when ``fx == fy`` (true for the D405); the principal point must be
    the image centre (``(W - 1) / 2, (H - 1) / 2``).
    """
    return math.degrees(2.0 * math.atan(0.5 * intrinsics.height / intrinsics.fy))


def set_depth_clip(
    model: Any, znear_m: float = DEPTH_ZNEAR_M, zfar_m: float = DEPTH_ZFAR_M
) -> None:
    """Set the render clip planes [m] of ``model`` (``mujoco.MjModel``) in place.

    MuJoCo stores them relative to the model's extent (``model.vis.map.znear * extent``), so
    call this after anything that changes ``model.stat.extent``.
    """
    if not 0.0 < znear_m < zfar_m:
        raise ConfigError(f"need 0 < znear_m < zfar_m, got {znear_m}, {zfar_m}")
    extent = float(model.stat.extent)
    if not extent > 0.0:
        raise ConfigError(f"model.stat.extent must be > 0, got {extent}")
    model.vis.map.znear = znear_m / extent
    model.vis.map.zfar = zfar_m / extent


def check_gl() -> None:
    """Raise ``PerceptionError`` where rendering cannot work in this process (mujoco took the
    display backend and there is no display; :mod:`inspect_env.core.gl`), before a GL call
    dies in ``gladLoadGL``."""
    problem = rendering_problem()
    if problem is not None:
        raise PerceptionError(problem)


class DepthRenderer:
    """Renders one MuJoCo camera to a depth image [m, planar z]; 0 where nothing is seen.

    The GL context is created on the first :meth:`render` in the calling process, never in
    ``__init__``, so an env holding a renderer can be pickled, spawned, or forked into
    workers that then render. A process that has rendered must not be forked into renderers:
    GL drivers keep threads and state a forked child does not get (Mesa's llvmpipe then
    hangs in ``mjr_render``, measured), so the child raises ``PerceptionError`` instead of
    hanging; use the ``spawn``/``forkserver`` start method or fork before the first render.
    Render only at control rate: one call per env step, not per physics substep.
    """

    def __init__(
        self,
        model: Any,
        intrinsics: Intrinsics,
        camera: str = CAMERA_NAME,
        hidden_groups: tuple[int, ...] = (),
    ) -> None:
        """``hidden_groups``: geom groups the camera does not draw (e.g. the arm's own links,
        which are behind the lens: software rasterisers still pay for every triangle)."""
        self._model = model
        self.intrinsics = intrinsics
        self.camera = camera
        self.hidden_groups = tuple(hidden_groups)
        self._option: Any = None
        self._renderer: Any = None
        self._pid: int | None = None
        self._zfar_m = 0.0

    def _build(self) -> None:
        inherited = _GL_PIDS - {os.getpid()}
        if inherited:
            raise PerceptionError(
                f"process {os.getpid()} was forked from {sorted(inherited)} after it created a "
                "GL context; rendering here would hang. Fork before the first render, or start "
                "workers with the 'spawn' or 'forkserver' method"
            )
        check_gl()
        import mujoco

        cam_id = mujoco.mj_name2id(self._model, mujoco.mjtObj.mjOBJ_CAMERA, self.camera)
        if cam_id < 0:
            raise PerceptionError(f"the model has no camera named {self.camera!r}")
        intr = self.intrinsics
        centred = (
            abs(intr.cx - (intr.width - 1) / 2) < 1e-6
            and abs(intr.cy - (intr.height - 1) / 2) < 1e-6
        )
        if not centred or abs(intr.fx - intr.fy) > 1e-9 * intr.fy:
            raise PerceptionError(
                "MuJoCo renders square pixels about the image centre: the intrinsics need "
                f"fx == fy and a centred principal point, got {intr}"
            )
        want = fovy_deg(intr)
        if abs(float(self._model.cam_fovy[cam_id]) - want) > 1e-3:
            raise PerceptionError(
                f"camera {self.camera!r} has fovy {self._model.cam_fovy[cam_id]:.4f} deg but the "
                f"intrinsics need {want:.4f} deg (set it from camera.fovy_deg at scene build time)"
            )
        h, w = self.intrinsics.shape
        # No multisampling: a depth camera has no anti-aliasing, the depth read back is the
        # same to the bit (measured on the randomised scenes) and llvmpipe renders ~30 % faster.
        # The context reads the setting when it is made, so the model's own value is restored.
        samples = int(self._model.vis.quality.offsamples)
        self._model.vis.quality.offsamples = 0
        try:
            self._renderer = mujoco.Renderer(self._model, height=h, width=w)
        finally:
            self._model.vis.quality.offsamples = samples
        _note_gl_used()  # the context is current right after it is made
        self._renderer.enable_depth_rendering()
        # Passes that colour the image and never write the depth a frame is read from:
        # shadows, reflections, the skybox, fog and haze. Off, the depth is the same to the bit
        # (tests/test_camera.py) and a render is 3-5 ms cheaper on llvmpipe (docs/parts.md).
        for flag in DEPTH_UNUSED_RENDER_FLAGS:
            self._renderer.scene.flags[getattr(mujoco.mjtRndFlag, flag)] = 0
        self._option = mujoco.MjvOption()
        for group in self.hidden_groups:
            self._option.geomgroup[group] = 0
        self._zfar_m = float(self._model.vis.map.zfar * self._model.stat.extent)
        self._pid = os.getpid()
        _GL_PIDS.add(self._pid)

    def render(self, data: Any) -> NDArray[np.float32]:
        """Depth image ``(H, W)`` float32 [m] of the camera at ``data``'s state (a new array)."""
        if self._renderer is not None and self._pid != os.getpid():
            _orphan(self._renderer)  # a forked child must not free the parent's context
            self._renderer = None
        if self._renderer is None:
            self._build()
        self._renderer.update_scene(data, camera=self.camera, scene_option=self._option)
        depth_m = self._renderer.render()
        depth_m[depth_m >= np.float32(self._zfar_m * (1.0 - 1e-4))] = 0.0
        return depth_m

    def close(self) -> None:
        """Free the GL context (if this process made one); rendering again rebuilds it."""
        if self._renderer is not None and self._pid == os.getpid():
            self._renderer.close()
        self._renderer = None

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        # GL contexts and MuJoCo's visual option structs do not pickle; both are rebuilt lazily.
        state["_renderer"] = state["_option"] = None
        return state


_GL_PIDS: set[int] = set()  # processes that created a GL context (inherited through fork)
_GL_USED: dict[int, dict[str, str]] = {}  # pid -> the GL it rendered with (see gl_used)


def _note_gl_used() -> None:
    if os.getpid() in _GL_USED:
        return
    try:
        from OpenGL import GL

        renderer = GL.glGetString(GL.GL_RENDERER).decode()
    except Exception as exc:  # noqa: BLE001 - a name we cannot read is recorded as unknown
        renderer = f"unknown ({type(exc).__name__})"
    _GL_USED[os.getpid()] = {
        "backend": os.environ.get("MUJOCO_GL", "default"),
        "renderer": renderer,
    }


def gl_used() -> dict[str, str] | None:
    """``{"backend": MUJOCO_GL, "renderer": GL_RENDERER}`` that this process has rendered
    depth with, or ``None`` if it has not rendered (what a run's provenance records, rather
    than what another process could have used)."""
    return _GL_USED.get(os.getpid())


_ORPHANS: list[Any] = []


def _orphan(renderer: Any) -> None:
    """Keep a renderer inherited through fork alive and inert, so GC never frees its context."""
    _ORPHANS.append(
        (getattr(renderer, "_gl_context", None), getattr(renderer, "_mjr_context", None))
    )
    for attr in ("_gl_context", "_mjr_context"):
        if hasattr(renderer, attr):
            setattr(renderer, attr, None)
