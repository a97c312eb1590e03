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

from animation_client.faces.shapes import vertex_attributes
from animation_client.faces.texture import fit_texture, opaque_triangles

FLAT_VS = """#version 330 core
layout(location = 0) in vec2 position;
layout(location = 1) in vec4 colour;
layout(location = 2) in vec2 edge;
uniform vec2 canvas;
out vec4 v_colour;
out vec2 v_edge;
void main() {
    gl_Position = vec4(position.x / canvas.x * 2.0 - 1.0, 1.0 - position.y / canvas.y * 2.0, 0.0, 1.0);
    v_colour = colour;
    v_edge = edge;
}
"""
# Analytic anti-aliasing (faces/shapes.py): v_edge holds the distances to the part's
# outline, in canvas units; a pixel d pixels inside it is covered 0.5 + d.
FLAT_FS = """#version 330 core
in vec4 v_colour;
in vec2 v_edge;
uniform float px;
out vec4 frag;
void main() {
    float cover = clamp(0.5 + min(v_edge.x, v_edge.y) * px, 0.0, 1.0);
    frag = vec4(v_colour.rgb, v_colour.a * cover);
}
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
# The texture has no mipmaps: sampling its base level directly spares the rasteriser the
# per-pixel level-of-detail derivatives (the same pixels).
GRID_FS = """#version 330 core
in vec2 v_tex;
uniform sampler2D face;
out vec4 frag;
void main() { frag = textureLod(face, v_tex, 0.0); }
"""


def _buffer(data: np.ndarray | None = None, target=gl.GL_ARRAY_BUFFER, usage=gl.GL_DYNAMIC_DRAW):
    buf = gl.GLuint()
    gl.glGenBuffers(1, ctypes.byref(buf))
    gl.glBindBuffer(target, buf)
    if data is not None:
        gl.glBufferData(target, data.nbytes, data.ctypes.data, usage)
    return buf


class FlatLayer:
    """Coloured triangles with analytic anti-aliased outlines and gradients (faces/shapes.py),
    re-uploaded each frame (a few thousand vertices at most)."""

    def __init__(self):
        self.program = ShaderProgram(Shader(FLAT_VS, "vertex"), Shader(FLAT_FS, "fragment"))
        self.vao = gl.GLuint()
        gl.glGenVertexArrays(1, ctypes.byref(self.vao))
        gl.glBindVertexArray(self.vao)
        self.vbo = _buffer()
        stride = 8 * 4
        gl.glEnableVertexAttribArray(0)
        gl.glVertexAttribPointer(0, 2, gl.GL_FLOAT, gl.GL_FALSE, stride, 0)
        gl.glEnableVertexAttribArray(1)
        gl.glVertexAttribPointer(1, 4, gl.GL_FLOAT, gl.GL_FALSE, stride, 8)
        gl.glEnableVertexAttribArray(2)
        gl.glVertexAttribPointer(2, 2, gl.GL_FLOAT, gl.GL_FALSE, stride, 24)
        gl.glBindVertexArray(0)
        self._capacity = 0
        self._viewport = (gl.GLint * 4)()

    def draw(self, parts, canvas: tuple[float, float]) -> None:
        """Draw parts (:class:`~animation_client.faces.shapes.Part`) in order, into the current
        viewport, which shows ``canvas`` (w, h) units."""
        if not parts:
            return
        counts = [p.triangles.shape[0] * 3 for p in parts]
        pos, colour, edge = vertex_attributes(parts)
        data = np.empty((len(pos), 8), np.float32)
        data[:, :2] = pos
        data[:, 2:6] = colour
        data[:, 6:] = edge
        gl.glGetIntegerv(gl.GL_VIEWPORT, self._viewport)
        self.program.use()
        self.program["canvas"] = canvas
        self.program["px"] = self._viewport[2] / canvas[0]
        gl.glBindVertexArray(self.vao)
        gl.glBindBuffer(gl.GL_ARRAY_BUFFER, self.vbo)
        if data.nbytes > self._capacity:
            self._capacity = data.nbytes * 2
            gl.glBufferData(gl.GL_ARRAY_BUFFER, self._capacity, None, gl.GL_DYNAMIC_DRAW)
        gl.glBufferSubData(gl.GL_ARRAY_BUFFER, 0, data.nbytes, data.ctypes.data)
        # Runs of opaque parts are drawn without blending: the same pixels, and a software
        # rasteriser then need not read back what it covers.
        start = 0
        for opaque, run in groupby(zip(parts, counts), key=lambda pc: pc[0].opaque):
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
        # Uploaded as BGRA, the layout of the framebuffer itself, so a software rasteriser
        # keeps the texels as they are instead of swizzling each sample (the same pixels).
        tex = np.ascontiguousarray(texture[..., [2, 1, 0, 3]], dtype=np.uint8)
        self.tex = gl.GLuint()
        gl.glGenTextures(1, ctypes.byref(self.tex))
        gl.glBindTexture(gl.GL_TEXTURE_2D, self.tex)
        gl.glPixelStorei(gl.GL_UNPACK_ALIGNMENT, 1)
        gl.glTexImage2D(
            gl.GL_TEXTURE_2D, 0, gl.GL_RGBA8, w, h, 0, gl.GL_BGRA, gl.GL_UNSIGNED_BYTE, tex.ctypes.data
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

    def bind(self, canvas: tuple[float, float], vao, vbo, data: np.ndarray) -> None:
        """Use the textured program and texture for ``canvas``; upload ``data`` into ``vbo``."""
        self.program.use()
        self.program["canvas"] = canvas
        gl.glActiveTexture(gl.GL_TEXTURE0)
        gl.glBindTexture(gl.GL_TEXTURE_2D, self.tex)
        self.program["face"] = 0
        gl.glBindVertexArray(vao)
        gl.glBindBuffer(gl.GL_ARRAY_BUFFER, vbo)
        gl.glBufferSubData(gl.GL_ARRAY_BUFFER, 0, data.nbytes, data.ctypes.data)

    def draw(self, positions: np.ndarray, canvas: tuple[float, float]) -> None:
        data = np.ascontiguousarray(positions, dtype=np.float32)
        self.bind(canvas, self.vao, self.pos, data)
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


class PatchLayer:
    """Small textured patches drawn over a :class:`GridLayer` with its texture and program
    (the morph face's eyes): positions and texture coordinates change every frame."""

    def __init__(self, grid: GridLayer, max_vertices: int = 512, max_indices: int = 4096):
        self.grid = grid
        self.vao = gl.GLuint()
        gl.glGenVertexArrays(1, ctypes.byref(self.vao))
        gl.glBindVertexArray(self.vao)
        self.vbo = _buffer(np.zeros((max_vertices, 4), np.float32))
        stride = 16
        gl.glEnableVertexAttribArray(0)
        gl.glVertexAttribPointer(0, 2, gl.GL_FLOAT, gl.GL_FALSE, stride, 0)
        gl.glEnableVertexAttribArray(1)
        gl.glVertexAttribPointer(1, 2, gl.GL_FLOAT, gl.GL_FALSE, stride, 8)
        self.ebo = _buffer(np.zeros(max_indices, np.uint32), gl.GL_ELEMENT_ARRAY_BUFFER)
        gl.glBindVertexArray(0)
        self.max_vertices, self.max_indices = max_vertices, max_indices

    def draw(self, patches, canvas: tuple[float, float]) -> None:
        """Draw ``(positions (V, 2), texcoords (V, 2), triangles (T, 3))`` patches, unblended."""
        if not patches:
            return
        verts, idx, base = [], [], 0
        for pos, uv, tris in patches:
            verts.append(np.hstack([pos, uv]))
            idx.append(np.asarray(tris, np.uint32).ravel() + base)
            base += len(pos)
        data = np.ascontiguousarray(np.concatenate(verts), np.float32)[: self.max_vertices]
        ind = np.ascontiguousarray(np.concatenate(idx), np.uint32)[: self.max_indices]
        ind = ind[: len(ind) - len(ind) % 3]
        g = self.grid
        g.bind(canvas, self.vao, self.vbo, data)
        gl.glBindBuffer(gl.GL_ELEMENT_ARRAY_BUFFER, self.ebo)
        gl.glBufferSubData(gl.GL_ELEMENT_ARRAY_BUFFER, 0, ind.nbytes, ind.ctypes.data)
        gl.glDisable(gl.GL_BLEND)
        gl.glDrawElements(gl.GL_TRIANGLES, len(ind), gl.GL_UNSIGNED_INT, 0)
        gl.glEnable(gl.GL_BLEND)
        gl.glBindVertexArray(0)
        g.program.stop()


def read_pixels(width: int, height: int) -> np.ndarray:
    """The current framebuffer as RGBA, shape (height, width, 4), row 0 at the top."""
    buf = (gl.GLubyte * (width * height * 4))()
    gl.glPixelStorei(gl.GL_PACK_ALIGNMENT, 1)
    gl.glReadPixels(0, 0, width, height, gl.GL_RGBA, gl.GL_UNSIGNED_BYTE, buf)
    return np.frombuffer(memoryview(buf), np.uint8).reshape(height, width, 4)[::-1].copy()


def begin_frame(background=(0.12, 0.12, 0.14, 1.0), clear: bool = True) -> None:
    """Start a frame: blending on; the window cleared unless the faces cover all of it."""
    if clear:
        gl.glClearColor(*background)
        gl.glClear(gl.GL_COLOR_BUFFER_BIT)
    gl.glEnable(gl.GL_BLEND)
    gl.glBlendFunc(gl.GL_SRC_ALPHA, gl.GL_ONE_MINUS_SRC_ALPHA)
