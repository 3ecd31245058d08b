"""Draw a character in a pose: f_cg = mean + Σ α_i · offset_i, blended in the vertex shader.

The mesh is drawn flat-shaded in its triangle order (painter's order: the
character file lists its parts back to front), with no depth test, in a
clean 2-D style where the mouth reads well. :class:`PuppetScene` draws into
whatever framebuffer is bound and never creates a context.
"""
from __future__ import annotations

import numpy as np

from .character import Character

MAX_COMPONENTS = 4
BACKGROUND = (0.78, 0.86, 0.92)

_VERTEX = """
#version 330
in vec2 in_pos;
in vec3 in_color;
in vec2 in_off0;
in vec2 in_off1;
in vec2 in_off2;
in vec2 in_off3;
uniform vec4 alpha;   // character coefficients, standard deviations
uniform vec4 view;    // scale.xy, offset.xy: character units -> clip space
out vec3 v_color;
void main() {
    vec2 p = in_pos + alpha.x * in_off0 + alpha.y * in_off1 + alpha.z * in_off2 + alpha.w * in_off3;
    gl_Position = vec4(p * view.xy + view.zw, 0.0, 1.0);
    v_color = in_color;
}
"""

_FRAGMENT = """
#version 330
in vec3 v_color;
out vec4 f_color;
void main() { f_color = vec4(v_color, 1.0); }
"""


class PuppetScene:
    """GPU resources of one character in one context.

    Parameters
    ----------
    ctx : moderngl.Context
    character : Character
        At most :data:`MAX_COMPONENTS` components are blended.
    """

    def __init__(self, ctx, character: Character) -> None:
        if character.n_components > MAX_COMPONENTS:
            raise ValueError(f"the renderer blends at most {MAX_COMPONENTS} components, "
                             f"{character.name} has {character.n_components}")
        self.ctx, self.character = ctx, character
        v = character.n_vertices
        offsets = np.zeros((MAX_COMPONENTS, v, 2), np.float32)
        offsets[: character.n_components] = character.offsets()
        data = np.hstack([character.mean.reshape(v, 2), character.colours] + list(offsets)).astype(np.float32)
        self._vbo = ctx.buffer(data.tobytes())
        self._ibo = ctx.buffer(character.triangles.astype(np.int32).tobytes())
        self._prog = ctx.program(vertex_shader=_VERTEX, fragment_shader=_FRAGMENT)
        self._vao = ctx.vertex_array(
            self._prog, [(self._vbo, "2f 3f 2f 2f 2f 2f", "in_pos", "in_color", "in_off0", "in_off1",
                          "in_off2", "in_off3")], self._ibo)
        lo, hi = character.keys.min(axis=(0, 1)), character.keys.max(axis=(0, 1))
        self._centre, self._extent = (lo + hi) / 2, (hi - lo) * 1.08  # a margin round every pose

    def _view(self, width: int, height: int) -> tuple[float, float, float, float]:
        # Fit the character's extent into the viewport, keeping its aspect ratio.
        scale = min(2.0 * width / self._extent[0], 2.0 * height / self._extent[1])
        sx, sy = scale / width, scale / height
        return (sx, sy, -self._centre[0] * sx, -self._centre[1] * sy)

    def draw(self, alpha, size: tuple[int, int], clear: bool = True) -> None:
        """Draw the pose ``alpha`` (character coefficients, SD; missing ones are 0) into the
        bound framebuffer of ``size`` = (width, height)."""
        a = np.zeros(MAX_COMPONENTS, np.float32)
        vals = np.asarray(alpha, np.float32).ravel()[: self.character.n_components]
        if not np.isfinite(vals).all():
            raise ValueError("pose coefficients must be finite")
        a[: vals.size] = vals
        self.ctx.viewport = (0, 0, size[0], size[1])
        if clear:
            self.ctx.clear(*BACKGROUND)
        self.ctx.disable(self.ctx.DEPTH_TEST | self.ctx.CULL_FACE)
        self._prog["alpha"].value = tuple(float(x) for x in a)
        self._prog["view"].value = self._view(*size)
        self._vao.render()

    def release(self) -> None:
        for r in (self._vao, self._prog, self._vbo, self._ibo):
            r.release()
