"""mjnav: the experiments of "A Critical Investigation of Deep RL for Navigation" on MuJoCo.

Importing mjnav chooses a headless GL backend (``MUJOCO_GL=egl``) unless one is already chosen;
it has no other side effect.  Start with :func:`mjnav.suite.load` or :mod:`mjnav.world.maps`.
"""

from mjnav._gl import choose_backend as _choose_backend

GL_BACKEND = _choose_backend()

__version__ = "0.1.0"
