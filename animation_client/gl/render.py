"""OpenGL drawing for the faces (needs a current pyglet GL context; import only from the app).

Two shader programs: flat-coloured triangles (the cartoon's layers, the morph
face's mouth interior, indicators) and the textured grid of the morph face.
Both take positions in face-canvas pixels (x right, y down) and map them to
the current viewport with one uniform, so a face is drawn into any rectangle
of the window by setting ``glViewport``.
"""

from __future__ import annotations

import ctypes
import sys
from itertools import groupby

import numpy as np
from pyglet import gl
from pyglet.graphics.shader import Shader, ShaderProgram

from animation_client.faces.texture import fit_texture, opaque_triangles

FLAT_VS = """#version 330 core
layout(location = 0) in vec2 position;
layout(location = 1) in vec4 colour;
uniform vec2 canvas;
out vec4 v_colour;
void main() {
    gl_Position = vec4(position.x / canvas.x * 2.0 - 1.0, 1.0 - position.y / canvas.y * 2.0, 0.0, 1.0);
    v_colour = colour;
}
"""
FLAT_FS = """#version 330 core
in vec4 v_colour;
out vec4 frag;
void main() { frag = v_colour; }
"""
GRID_VS = """#version 330 core
layout(location = 0) in vec2 position;
layout(location = 1) in vec2 texcoord;
uniform vec2 canvas;
out vec2 v_tex;
void main() {
    gl_Position = vec4(position.x / canvas.x * 2.0 - 1.0, 1.0 - position.y / canvas.y * 2.0, 0.0, 1.0);
    v_tex = texcoord;
}
"""
GRID_FS = """#version 330 core
in vec2 v_tex;
uniform sampler2D face;
out vec4 frag;
void main() { frag = texture(face, v_tex); }
"""


def _buffer(data: np.ndarray | None = None, target=gl.GL_ARRAY_BUFFER, usage=gl.GL_DYNAMIC_DRAW):
    buf = gl.GLuint()
    gl.glGenBuffers(1, ctypes.byref(buf))
    gl.glBindBuffer(target, buf)
    if data is not None:
        gl.glBufferData(target, data.nbytes, data.ctypes.data, usage)
    return buf


class FlatLayer:
    """Flat-coloured triangles, re-uploaded each frame (a few thousand vertices at most)."""

    def __init__(self):
        self.program = ShaderProgram(Shader(FLAT_VS, "vertex"), Shader(FLAT_FS, "fragment"))
        self.vao = gl.GLuint()
        gl.glGenVertexArrays(1, ctypes.byref(self.vao))
        gl.glBindVertexArray(self.vao)
        self.vbo = _buffer()
        stride = 6 * 4
        gl.glEnableVertexAttribArray(0)
        gl.glVertexAttribPointer(0, 2, gl.GL_FLOAT, gl.GL_FALSE, stride, 0)
        gl.glEnableVertexAttribArray(1)
        gl.glVertexAttribPointer(1, 4, gl.GL_FLOAT, gl.GL_FALSE, stride, 8)
        gl.glBindVertexArray(0)
        self._capacity = 0

    def draw(self, parts, canvas: tuple[float, float]) -> None:
        """Draw parts (objects with ``colour`` and ``triangles`` (K, 3, 2)) in order."""
        if not parts:
            return
        verts = np.concatenate([p.triangles.reshape(-1, 2) for p in parts])
        counts = [p.triangles.shape[0] * 3 for p in parts]
        colours = np.repeat(np.asarray([p.colour for p in parts], np.float32) / 255.0, counts, axis=0)
        data = np.empty((len(verts), 6), np.float32)
        data[:, :2] = verts
        data[:, 2:] = colours
        self.program.use()
        self.program["canvas"] = canvas
        gl.glBindVertexArray(self.vao)
        gl.glBindBuffer(gl.GL_ARRAY_BUFFER, self.vbo)
        if data.nbytes > self._capacity:
            self._capacity = data.nbytes * 2
            gl.glBufferData(gl.GL_ARRAY_BUFFER, self._capacity, None, gl.GL_DYNAMIC_DRAW)
        gl.glBufferSubData(gl.GL_ARRAY_BUFFER, 0, data.nbytes, data.ctypes.data)
        # Runs of opaque parts are drawn without blending: the same pixels, and a software
        # rasteriser then need not read back what it covers.
        start = 0
        for opaque, run in groupby(zip(parts, counts), key=lambda pc: pc[0].colour[3] >= 255):
            n = sum(c for _, c in run)
            if opaque:
                gl.glDisable(gl.GL_BLEND)
            gl.glDrawArrays(gl.GL_TRIANGLES, start, n)
            if opaque:
                gl.glEnable(gl.GL_BLEND)
            start += n
        gl.glBindVertexArray(0)
        self.program.stop()


class GridLayer:
    """The morph face: a textured grid whose node positions change every frame.

    Parameters
    ----------
    texture : ndarray, shape (h, w, 4), uint8
        RGBA, row 0 at the top.
    texcoords : ndarray, shape (N, 2)
        Per-node texture coordinates in [0, 1] (fixed).
    triangles : ndarray, shape (T, 3)
        Node indices.
    """

    def __init__(self, texture: np.ndarray, texcoords: np.ndarray, triangles: np.ndarray):
        self.program = ShaderProgram(Shader(GRID_VS, "vertex"), Shader(GRID_FS, "fragment"))
        # A texture larger than the GPU takes is refused by glTexImage2D: scale it to fit
        # (texture coordinates are normalised, so the mapping is unchanged).
        limit = gl.GLint()
        gl.glGetIntegerv(gl.GL_MAX_TEXTURE_SIZE, ctypes.byref(limit))
        texture, note = fit_texture(texture, limit.value)
        if note:
            print(f"animation-client: warning: {note}", file=sys.stderr, flush=True)
        h, w = texture.shape[:2]
        tex = np.ascontiguousarray(texture, dtype=np.uint8)
        self.tex = gl.GLuint()
        gl.glGenTextures(1, ctypes.byref(self.tex))
        gl.glBindTexture(gl.GL_TEXTURE_2D, self.tex)
        gl.glPixelStorei(gl.GL_UNPACK_ALIGNMENT, 1)
        gl.glTexImage2D(
            gl.GL_TEXTURE_2D, 0, gl.GL_RGBA8, w, h, 0, gl.GL_RGBA, gl.GL_UNSIGNED_BYTE, tex.ctypes.data
        )
        for k, v in (
            (gl.GL_TEXTURE_MIN_FILTER, gl.GL_LINEAR),
            (gl.GL_TEXTURE_MAG_FILTER, gl.GL_LINEAR),
            (gl.GL_TEXTURE_WRAP_S, gl.GL_CLAMP_TO_EDGE),
            (gl.GL_TEXTURE_WRAP_T, gl.GL_CLAMP_TO_EDGE),
        ):
            gl.glTexParameteri(gl.GL_TEXTURE_2D, k, v)
        self.n_nodes = len(texcoords)
        self.vao = gl.GLuint()
        gl.glGenVertexArrays(1, ctypes.byref(self.vao))
        gl.glBindVertexArray(self.vao)
        self.pos = _buffer(np.zeros((self.n_nodes, 2), np.float32))
        gl.glEnableVertexAttribArray(0)
        gl.glVertexAttribPointer(0, 2, gl.GL_FLOAT, gl.GL_FALSE, 0, 0)
        self.uv = _buffer(np.ascontiguousarray(texcoords, np.float32), usage=gl.GL_STATIC_DRAW)
        gl.glEnableVertexAttribArray(1)
        gl.glVertexAttribPointer(1, 2, gl.GL_FLOAT, gl.GL_FALSE, 0, 0)
        # The triangles over opaque texels first, drawn without blending (the same pixels,
        # cheaper for a software rasteriser), then those over the mouth slit and any
        # other transparency, blended. Grid triangles never overlap (the fold guard), so
        # the order of drawing them does not show.
        tri = np.asarray(triangles)
        opaque = opaque_triangles(texture, texcoords, tri)
        idx = np.ascontiguousarray(np.concatenate([tri[opaque], tri[~opaque]]), np.uint32)
        self.n_indices = idx.size
        self.n_opaque = int(opaque.sum()) * 3
        self.ebo = _buffer(idx, gl.GL_ELEMENT_ARRAY_BUFFER, gl.GL_STATIC_DRAW)
        gl.glBindVertexArray(0)

    def draw(self, positions: np.ndarray, canvas: tuple[float, float]) -> None:
        data = np.ascontiguousarray(positions, dtype=np.float32)
        self.program.use()
        self.program["canvas"] = canvas
        gl.glActiveTexture(gl.GL_TEXTURE0)
        gl.glBindTexture(gl.GL_TEXTURE_2D, self.tex)
        self.program["face"] = 0
        gl.glBindVertexArray(self.vao)
        gl.glBindBuffer(gl.GL_ARRAY_BUFFER, self.pos)
        gl.glBufferSubData(gl.GL_ARRAY_BUFFER, 0, data.nbytes, data.ctypes.data)
        if self.n_opaque:
            gl.glDisable(gl.GL_BLEND)
            gl.glDrawElements(gl.GL_TRIANGLES, self.n_opaque, gl.GL_UNSIGNED_INT, 0)
            gl.glEnable(gl.GL_BLEND)
        if self.n_indices > self.n_opaque:
            gl.glDrawElements(
                gl.GL_TRIANGLES, self.n_indices - self.n_opaque, gl.GL_UNSIGNED_INT, self.n_opaque * 4
            )
        gl.glBindVertexArray(0)
        self.program.stop()


def read_pixels(width: int, height: int) -> np.ndarray:
    """The current framebuffer as RGBA, shape (height, width, 4), row 0 at the top."""
    buf = (gl.GLubyte * (width * height * 4))()
    gl.glPixelStorei(gl.GL_PACK_ALIGNMENT, 1)
    gl.glReadPixels(0, 0, width, height, gl.GL_RGBA, gl.GL_UNSIGNED_BYTE, buf)
    return np.frombuffer(memoryview(buf), np.uint8).reshape(height, width, 4)[::-1].copy()


def begin_frame(background=(0.12, 0.12, 0.14, 1.0)) -> None:
    gl.glClearColor(*background)
    gl.glClear(gl.GL_COLOR_BUFFER_BIT)
    gl.glEnable(gl.GL_BLEND)
    gl.glBlendFunc(gl.GL_SRC_ALPHA, gl.GL_ONE_MINUS_SRC_ALPHA)
