"""The one module that owns OpenGL: headless EGL platform, the moderngl context, pyrender's renderers.

Importing this module sets ``PYOPENGL_PLATFORM=egl`` (unless the user chose another platform) before any
OpenGL import, so users never set it themselves. Nothing here creates a GL context at import time: contexts
and renderers are created lazily on first use and then reused for the whole process.

Device choice: ``ARC6D_EGL_DEVICE=<index>`` selects the EGL device for both moderngl and pyrender (on a CUDA
machine EGL normally enumerates the NVIDIA GPU first; on CPU machines Mesa llvmpipe is the only device).

Context switching: pyrender makes its own context current on every ``render`` call; moderngl work must
therefore run inside ``with moderngl_context():`` (moderngl makes its context current on ``__enter__``).
"""

from __future__ import annotations

import os
import warnings

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

from functools import lru_cache  # noqa: E402

import numpy as np  # noqa: E402

EGL_DEVICE_ENV = "ARC6D_EGL_DEVICE"
EGL_APT_PACKAGES = "libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1"


class GLUnavailableError(RuntimeError):
    """Headless OpenGL (EGL) could not be initialised on this machine."""


def _unavailable(what: str, err: BaseException) -> GLUnavailableError:
    return GLUnavailableError(
        f"{what} failed: {type(err).__name__}: {err}. arc6d renders headless through EGL "
        f"(PYOPENGL_PLATFORM={os.environ.get('PYOPENGL_PLATFORM')}). On Debian/Ubuntu install: "
        f"apt-get install {EGL_APT_PACKAGES}; on a GPU machine the NVIDIA driver provides EGL. "
        f"Select a device with {EGL_DEVICE_ENV}=<index>."
    )


def egl_device_index() -> int | None:
    """The EGL device index requested through ``ARC6D_EGL_DEVICE``, or None for the default device."""
    value = os.environ.get(EGL_DEVICE_ENV, "").strip()
    if not value:
        return None
    try:
        return int(value)
    except ValueError as err:
        raise GLUnavailableError(f"{EGL_DEVICE_ENV}={value!r} is not an integer device index") from err


def ensure_pyrender_numpy_compat() -> None:
    """Make pyrender 0.1.45 importable and usable with numpy 2.

    pyrender uses ``np.infty`` (in ``Mesh.bounds``), an alias numpy 2.0 removed; restore it as ``np.inf``.
    Idempotent and harmless on numpy 1.x, where the alias still exists.
    """
    if not hasattr(np, "infty"):
        setattr(np, "infty", np.inf)  # noqa: B010  (an attribute numpy's stubs no longer declare)
    # PyOpenGL 3.1.0 reads pixels with ndarray.tostring(), deprecated (still present) in numpy 2: silence it.
    warnings.filterwarnings("ignore", message=r".*tostring\(\) is deprecated", category=DeprecationWarning)


def ensure_pyopengl_python312_compat() -> None:
    """Make PyOpenGL 3.1.0 (pyrender's pin) pass ``ctypes.byref`` arguments on Python >= 3.12.

    PyOpenGL 3.1.0 finds its handler for ``byref()`` values by the type's name, ``builtins.CArgObject``;
    Python 3.12 names that type ``_ctypes.CArgObject``, so every call that fills a byref (``glGenTextures(1)``
    in pyrender's texture upload, ...) fails with "No array-type handler for type _ctypes.type". Add the new
    name to that handler's names, as PyOpenGL 3.1.7 does. Idempotent; nothing changes on Python 3.11.
    Imports ``OpenGL`` (not its platform): call it only where PyOpenGL is about to be used.
    """
    from OpenGL.plugins import FormatHandler

    handler = FormatHandler.by_name("ctypesparameter")
    if handler is not None and isinstance(handler.check, list) and "_ctypes.CArgObject" not in handler.check:
        handler.check.append("_ctypes.CArgObject")


@lru_cache(maxsize=None)
def import_pyrender():
    """Import and return the ``pyrender`` module on the EGL platform (numpy-2 and Python-3.12 shims applied)."""
    ensure_pyrender_numpy_compat()
    device = egl_device_index()
    if device is not None:
        os.environ.setdefault("EGL_DEVICE_ID", str(device))  # read by pyrender.OffscreenRenderer
    try:
        ensure_pyopengl_python312_compat()
        import pyrender
    except Exception as err:  # ImportError, OpenGL platform errors
        raise _unavailable("importing pyrender", err) from err
    return pyrender


@lru_cache(maxsize=1)
def moderngl_context():
    """The process-wide standalone moderngl context (EGL, OpenGL >= 3.3), created on first call.

    Use it as ``with moderngl_context() as ctx:`` around GL work so it is current (pyrender switches
    contexts on every render).
    """
    try:
        import moderngl
    except Exception as err:
        raise _unavailable("importing moderngl", err) from err
    kwargs = {"backend": "egl", "require": 330}
    device = egl_device_index()
    if device is not None:
        kwargs["device_index"] = device
    try:
        return moderngl.create_standalone_context(**kwargs)
    except Exception as err:
        raise _unavailable("creating a moderngl EGL context", err) from err


PYRENDER_MSAA_SAMPLES = 4
"""pyrender 0.1.45 always renders colour with 4x MSAA."""


def offscreen_renderer(width: int, height: int, msaa_samples: int = PYRENDER_MSAA_SAMPLES):
    """A cached ``pyrender.OffscreenRenderer`` for ``width`` x ``height`` images with ``msaa_samples`` (4 or 0).

    ``msaa_samples=0`` turns pyrender's fixed 4x multisampling off (aliased edges; ~3.5x faster on llvmpipe).
    """
    return _offscreen_renderer(int(width), int(height), int(msaa_samples))


@lru_cache(maxsize=None)
def _offscreen_renderer(width: int, height: int, msaa_samples: int):
    pyrender = import_pyrender()
    try:
        renderer = pyrender.OffscreenRenderer(width, height)
    except Exception as err:
        raise _unavailable(f"creating a pyrender OffscreenRenderer({width}, {height})", err) from err
    if msaa_samples != PYRENDER_MSAA_SAMPLES:
        _set_pyrender_msaa_samples(renderer, msaa_samples)
    return renderer


def _set_pyrender_msaa_samples(offscreen, samples: int) -> None:
    """Make ``offscreen`` allocate its multisample buffers with ``samples`` instead of pyrender's fixed 4.

    pyrender 0.1.45 (pinned) hard-codes the count in ``Renderer._configure_main_framebuffer``, which runs
    lazily on the first render; wrap that method on this renderer only, swapping the GL allocation call that
    method looks up in ``pyrender.renderer`` for the duration of the call.
    """
    import pyrender.renderer as pyrender_renderer

    inner = offscreen._renderer
    configure = inner._configure_main_framebuffer

    def configure_with_samples():
        allocate = pyrender_renderer.glRenderbufferStorageMultisample
        pyrender_renderer.glRenderbufferStorageMultisample = lambda target, _samples, fmt, w, h: allocate(
            target, samples, fmt, w, h
        )
        try:
            configure()
        finally:
            pyrender_renderer.glRenderbufferStorageMultisample = allocate

    inner._configure_main_framebuffer = configure_with_samples
