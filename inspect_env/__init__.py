"""inspect-env: a Gymnasium + MuJoCo UR5e with an eye-in-hand D405 for surface alignment.

Importing the package first picks MuJoCo's GL backend for a machine without a display
(``MUJOCO_GL=egl`` where it is unset and there is no ``DISPLAY``/``WAYLAND_DISPLAY``;
:mod:`inspect_env.core.gl`), before anything imports mujoco, which reads it once on import.
"""

__version__ = "0.1.0"

from inspect_env.core.gl import choose_backend as _choose_gl_backend

_choose_gl_backend()

from inspect_env.envs.registration import register_envs as _register_envs  # noqa: E402

_register_envs()
