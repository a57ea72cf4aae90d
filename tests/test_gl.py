"""The GL owner module: numpy-2 shim, lazy imports, cached contexts/renderers, clear EGL errors."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from refiner import gl

# PyOpenGL 3.1.0 calls ndarray.tostring() (deprecated in numpy 2); refiner.gl silences it outside pytest.
pytestmark = [pytest.mark.gl, pytest.mark.filterwarnings("ignore:.*tostring.*:DeprecationWarning")]


def test_shim_restores_np_infty_and_pyrender_imports(monkeypatch):
    monkeypatch.delattr(np, "infty", raising=False)
    gl.ensure_pyrender_numpy_compat()
    assert np.infty == np.inf
    pyrender = gl.import_pyrender()
    assert hasattr(pyrender, "OffscreenRenderer")
    assert pyrender.Mesh is not None


def test_pyopengl_knows_the_python312_byref_type():
    gl.import_pyrender()
    from OpenGL.plugins import FormatHandler

    assert "_ctypes.CArgObject" in FormatHandler.by_name("ctypesparameter").check
    gl.ensure_pyopengl_python312_compat()  # idempotent
    assert FormatHandler.by_name("ctypesparameter").check.count("_ctypes.CArgObject") == 1


def test_importing_refiner_sets_egl_and_creates_no_context():
    code = (
        "import os, sys\n"
        "import refiner, refiner.mesh, refiner.gbuffer, refiner.render\n"
        "gl_mods = [m for m in sys.modules if m.split('.')[0] in ('OpenGL', 'moderngl', 'pyrender', 'glcontext')]\n"
        "assert not gl_mods, gl_mods\n"
        "assert os.environ['PYOPENGL_PLATFORM'] == 'egl'\n"
        "print('ok')\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "PYOPENGL_PLATFORM"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


def test_moderngl_context_is_shared_and_renders_float32():
    ctx = gl.moderngl_context()
    assert gl.moderngl_context() is ctx
    with ctx:
        rb = ctx.renderbuffer((4, 2), 1, dtype="f4")
        fbo = ctx.framebuffer([rb])
        fbo.use()
        fbo.clear(0.123456789, 0.0, 0.0, 0.0)
        value = np.frombuffer(fbo.read(components=1, dtype="f4"), np.float32)
        fbo.release()
        rb.release()
    np.testing.assert_array_equal(value, np.float32(0.123456789))  # not quantised to 1/255


def test_offscreen_renderer_is_cached_per_size():
    a = gl.offscreen_renderer(64, 48)
    assert gl.offscreen_renderer(64, 48) is a and gl.offscreen_renderer(64.0, 48, 4) is a
    assert gl.offscreen_renderer(64, 48, msaa_samples=0) is not a
    b = gl.offscreen_renderer(48, 64)
    assert b is not a and (b.viewport_width, b.viewport_height) == (48, 64)


def test_egl_device_index_from_environment(monkeypatch):
    monkeypatch.delenv(gl.EGL_DEVICE_ENV, raising=False)
    assert gl.egl_device_index() is None
    monkeypatch.setenv(gl.EGL_DEVICE_ENV, "1")
    assert gl.egl_device_index() == 1
    monkeypatch.setenv(gl.EGL_DEVICE_ENV, "gpu0")
    with pytest.raises(gl.GLUnavailableError, match="ARC6D_EGL_DEVICE"):
        gl.egl_device_index()


def test_missing_egl_device_gives_a_clear_error(monkeypatch):
    monkeypatch.setenv(gl.EGL_DEVICE_ENV, "999")
    with pytest.raises(gl.GLUnavailableError) as err:
        gl.moderngl_context.__wrapped__()  # uncached: a fresh context on device 999
    message = str(err.value)
    assert "libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1" in message and "ARC6D_EGL_DEVICE" in message
