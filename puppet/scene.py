"""Draw a character in a pose: morph targets blended on the GPU, textured, lit, depth-tested.

Every character arrives as a :class:`~lipcap.puppet.render_model.RenderModel` (the dog: one flat,
unlit part whose morph targets are its PCA offsets; an imported head: its glTF primitives and
morph targets). Per frame the CPU turns α_cg into morph weights (``character.weights``) and hands
the non-zero ones to the vertex shader as a uniform array; the deltas live in float textures
(texel ``target · V + vertex``), so a head with 52 targets costs only the targets a pose uses.

Lit parts are Blinn-Phong (a key light above-left of the camera, ambient, a specular highlight;
base colour × texture × vertex colour, sRGB textures decoded, the result encoded to sRGB); unlit
parts draw their colours as given. The depth test is LEQUAL, so the flat dog (all at z = 0) keeps
its painter's order. The camera looks down −Z at the model's frame box, fitted to the viewport.
:class:`PuppetScene` draws into whatever framebuffer is bound and never creates a context.
"""
from __future__ import annotations

import math

import numpy as np

MAX_ACTIVE = 64  # morph targets blended at once (the weights a pose leaves non-zero)
TEXTURE_WIDTH = 4096
BACKGROUND = (0.78, 0.86, 0.92)
FOV_Y = math.radians(22.0)
LIGHT = np.array([-0.45, 0.6, 1.0]) / np.linalg.norm([-0.45, 0.6, 1.0])

_VERTEX = f"""
#version 330
in vec3 in_pos;
in vec3 in_normal;
in vec2 in_uv;
in vec4 in_colour;
uniform sampler2D deltas;    // position deltas, texel (i % W, i / W), i = target * n_vertices + vertex
uniform sampler2D ndeltas;   // normal deltas, same layout
uniform int n_vertices;
uniform int n_active;
uniform int target[{MAX_ACTIVE}];
uniform float weight[{MAX_ACTIVE}];
uniform mat4 mvp;
out vec3 v_world;
out vec3 v_normal;
out vec2 v_uv;
out vec4 v_colour;
void main() {{
    vec3 p = in_pos;
    vec3 n = in_normal;
    for (int k = 0; k < n_active; ++k) {{
        int i = target[k] * n_vertices + gl_VertexID;
        ivec2 t = ivec2(i % {TEXTURE_WIDTH}, i / {TEXTURE_WIDTH});
        p += weight[k] * texelFetch(deltas, t, 0).xyz;
        n += weight[k] * texelFetch(ndeltas, t, 0).xyz;
    }}
    gl_Position = mvp * vec4(p, 1.0);
    v_world = p;
    v_normal = n;
    v_uv = in_uv;
    v_colour = in_colour;
}}
"""

# Compiled once per kind of part (lit or not, textured or not): llvmpipe runs both sides of a branch
# on a uniform, and the lighting would cost the flat dog's every sample.
_FRAGMENT = """
#version 330
in vec3 v_world;
in vec3 v_normal;
in vec2 v_uv;
in vec4 v_colour;
uniform vec4 base_colour;
uniform sampler2D colour_map;
uniform vec3 light;
uniform vec3 eye;
out vec4 f_color;
void main() {
    vec4 c = base_colour * v_colour;
#if UNLIT
#if TEXTURED
    c *= texture(colour_map, v_uv);
#endif
    f_color = vec4(c.rgb, 1.0);
#else
#if TEXTURED
    vec3 t = texture(colour_map, v_uv).rgb;
    c.rgb *= t * t;  // sRGB -> linear, gamma 2
#endif
    vec3 n = normalize(v_normal);
    if (!gl_FrontFacing) n = -n;
    vec3 h = normalize(light + normalize(eye - v_world));
    float diffuse = max(dot(n, light), 0.0);
    float s = max(dot(n, h), 0.0);
    s *= s; s *= s; s *= s; s *= s; s *= s;  // ^32: Blinn-Phong's highlight without pow()
    vec3 lit = c.rgb * (0.22 + 0.78 * diffuse) + (diffuse > 0.0 ? 0.12 * s : 0.0);
    f_color = vec4(sqrt(clamp(lit, 0.0, 1.0)), 1.0);  // linear -> sRGB, gamma 2
#endif
}
"""


def _perspective(fov_y: float, aspect: float, near: float, far: float) -> np.ndarray:
    f = 1.0 / math.tan(fov_y / 2)
    return np.array([[f / aspect, 0, 0, 0], [0, f, 0, 0],
                     [0, 0, (far + near) / (near - far), 2 * far * near / (near - far)], [0, 0, -1, 0]])


def camera(lo: np.ndarray, hi: np.ndarray, model_lo: np.ndarray, model_hi: np.ndarray,
           size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """(mvp (4, 4), eye (3,)): a camera on +Z looking down −Z that fits the box ``lo``–``hi`` into
    a viewport of ``size`` = (width, height), keeping the aspect ratio; near and far planes
    enclose the whole model (``model_lo``–``model_hi``)."""
    aspect = size[0] / size[1]
    centre, half = (lo + hi) / 2, np.maximum((hi - lo) / 2, 1e-6)
    fit = max(half[1], half[0] / aspect)
    dist = fit / math.tan(FOV_Y / 2)
    eye = np.array([centre[0], centre[1], hi[2] + dist])
    near = max(1e-4, eye[2] - model_hi[2]) * 0.5
    far = (eye[2] - model_lo[2]) * 1.5 + 1e-3
    view = np.eye(4)
    view[:3, 3] = -eye
    return _perspective(FOV_Y, aspect, near, far) @ view, eye


def _set(prog, name: str, value) -> None:
    """Set a uniform the compiler may have removed (an unlit program has no light)."""
    if name in prog:
        prog[name].value = value


class PuppetScene:
    """GPU resources of one character in one context.

    Parameters
    ----------
    ctx : moderngl.Context
    character : Character or MorphCharacter
        Anything with ``render_model()`` and ``weights(alpha)``.
    """

    def __init__(self, ctx, character) -> None:
        self.ctx, self.character = ctx, character
        m = self.model = character.render_model()
        v = m.n_vertices
        data = np.hstack([m.positions, m.normals, m.uv, m.colours]).astype(np.float32)
        self._vbo = ctx.buffer(data.tobytes())
        self._ibo = ctx.buffer(np.ascontiguousarray(m.triangles, np.int32).tobytes())
        self._progs, self._vaos = {}, {}
        for kind in sorted({(p.unlit, p.texture >= 0) for p in m.parts}):
            fs = _FRAGMENT.replace("#version 330", f"#version 330\n#define UNLIT {int(kind[0])}\n"
                                                   f"#define TEXTURED {int(kind[1])}", 1)
            prog = self._progs[kind] = ctx.program(vertex_shader=_VERTEX, fragment_shader=fs)
            # Attributes a program does not use (an unlit one has no normals) are skipped as padding.
            layout = [(n, k) for n, k in (("in_pos", 3), ("in_normal", 3), ("in_uv", 2), ("in_colour", 4))]
            fmt = " ".join(f"{k}f" if n in prog else f"{k}x4" for n, k in layout)
            self._vaos[kind] = ctx.vertex_array(prog, [(self._vbo, fmt, *(n for n, _ in layout if n in prog))],
                                                self._ibo)
        self._deltas = [self._delta_texture(d, v) for d in (m.targets, m.target_normals)]
        self._textures = []
        for img in m.textures:
            tex = ctx.texture((img.shape[1], img.shape[0]), 4, np.ascontiguousarray(img, np.uint8).tobytes())
            tex.build_mipmaps()
            tex.filter = (ctx.LINEAR_MIPMAP_LINEAR, ctx.LINEAR)
            self._textures.append(tex)
        for prog in self._progs.values():
            for name, value in (("n_vertices", v), ("deltas", 0), ("ndeltas", 1)):
                _set(prog, name, value)
            _set(prog, "colour_map", 2)
            _set(prog, "light", tuple(float(x) for x in LIGHT))
        self._model_lo, self._model_hi = m.positions.min(axis=0), m.positions.max(axis=0)
        self._model_lo = np.minimum(self._model_lo, m.frame_lo)
        self._model_hi = np.maximum(self._model_hi, m.frame_hi)

    def _delta_texture(self, deltas: np.ndarray, v: int):
        flat = np.ascontiguousarray(deltas, np.float32).reshape(-1, 3)
        rows = max(1, -(-flat.shape[0] // TEXTURE_WIDTH))
        texels = np.zeros((rows * TEXTURE_WIDTH, 3), np.float32)
        texels[: flat.shape[0]] = flat
        tex = self.ctx.texture((TEXTURE_WIDTH, rows), 3, texels.tobytes(), dtype="f4")
        tex.filter = (self.ctx.NEAREST, self.ctx.NEAREST)
        return tex

    def project(self, points: np.ndarray, size: tuple[int, int]) -> np.ndarray:
        """Pixel positions (N, 2) (x = column, y = row from the top, pixel centres at +0.5) of world
        points (N, 3) in a frame of ``size``, as :meth:`draw` places them."""
        mvp, _ = camera(self.model.frame_lo, self.model.frame_hi, self._model_lo, self._model_hi, size)
        p = np.c_[np.asarray(points, np.float64), np.ones(len(points))] @ mvp.T
        ndc = p[:, :2] / p[:, 3:4]
        return np.c_[(ndc[:, 0] + 1) / 2 * size[0], (1 - ndc[:, 1]) / 2 * size[1]]

    def _view(self, width: int, height: int) -> tuple[float, float, float, float]:
        """(scale.xy, offset.xy) from the z = 0 plane to clip space (a flat character's 2-D view)."""
        mvp, _ = camera(self.model.frame_lo, self.model.frame_hi, self._model_lo, self._model_hi, (width, height))
        w = mvp[3, 3]  # a point at z = 0 lies this far in front of the camera
        return (mvp[0, 0] / w, mvp[1, 1] / w, mvp[0, 3] / w, mvp[1, 3] / w)

    def active_weights(self, alpha) -> tuple[np.ndarray, np.ndarray]:
        """(target indices, weights) the vertex shader blends for pose ``alpha``: the non-zero
        weights, the largest first, at most :data:`MAX_ACTIVE`."""
        vals = np.asarray(alpha, np.float64).ravel()[: self.character.n_components]
        if not np.isfinite(vals).all():
            raise ValueError("pose coefficients must be finite")
        w = self.character.weights(vals)
        idx = np.nonzero(np.abs(w) > 1e-6)[0]
        idx = idx[np.argsort(-np.abs(w[idx]), kind="stable")][:MAX_ACTIVE]
        return idx, w[idx]

    def draw(self, alpha, size: tuple[int, int], clear: bool = True) -> None:
        """Draw the pose ``alpha`` (character coefficients, SD; missing ones are 0) into the
        bound framebuffer of ``size`` = (width, height)."""
        idx, w = self.active_weights(alpha)
        ctx = self.ctx
        ctx.viewport = (0, 0, size[0], size[1])
        if clear:
            ctx.clear(*BACKGROUND, depth=1.0)
        ctx.enable(ctx.DEPTH_TEST)
        ctx.disable(ctx.CULL_FACE)
        ctx.depth_func = "<="  # equal depth: later triangles win (the flat dog's painter's order)
        targets = np.zeros(MAX_ACTIVE, np.int32)
        weights = np.zeros(MAX_ACTIVE, np.float32)
        targets[: idx.size], weights[: idx.size] = idx, w
        mvp, eye = camera(self.model.frame_lo, self.model.frame_hi, self._model_lo, self._model_hi, size)
        mvp = mvp.T.astype(np.float32).tobytes()  # GL wants column-major
        for prog in self._progs.values():
            prog["mvp"].write(mvp)
            if "n_active" in prog:  # a character without morph targets has none
                prog["n_active"].value = int(idx.size)
                prog["target"].write(targets.tobytes())
                prog["weight"].write(weights.tobytes())
            _set(prog, "eye", tuple(float(x) for x in eye))
        self._deltas[0].use(0)
        self._deltas[1].use(1)
        for part in self.model.parts:
            kind = (part.unlit, part.texture >= 0)
            if kind[1]:
                self._textures[part.texture].use(2)
            self._progs[kind]["base_colour"].value = part.base_colour
            self._vaos[kind].render(vertices=part.count * 3, first=part.first * 3)

    def release(self) -> None:
        for r in (*self._vaos.values(), *self._progs.values(), self._vbo, self._ibo, *self._deltas,
                  *self._textures):
            r.release()
