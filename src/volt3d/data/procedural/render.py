"""Headless OpenGL renderer of procedural objects in the look of the ShapeNet-R2N2 renders.

Output: uint8 RGBA (S, S, 4) per view, S = 137, transparent background; alpha is the antialiased
coverage and is not premultiplied (rgb is the object's colour on partially covered edge pixels),
and fully transparent pixels are black, as in the real files.

How: all views of an object are drawn in one instanced call, each into its own tile of an atlas at
``supersample`` times the resolution (key light + fill + hemispheric ambient + a soft Blinn-Phong
highlight, smooth or flat normals as the parts give them, lit on both sides). One pass then filters
each pixel with a box ``1 + 2 * spread / supersample`` pixels wide, as bilinear fetches of 2 x 2
texel blocks, and un-premultiplies; the atlas is read back once. Blender's pixel filter (the R2N2
renders) is wider than one pixel; the defaults ``supersample = 2, spread = 1`` (a 2 px box over
4 x 4 supersamples, 17 coverage levels) give about the real renders' fraction of partially covered
object pixels (0.23 against 0.21 measured on real renders) in less than half the CPU time of
supersampling 4 x 4. Tiles are separated by a transparent
gutter so that no filter reaches into a neighbour's view.

The camera is ``volt3d.data.camera``'s R2N2 camera, so a render and the voxel grid line up exactly
as in the real data.

Materials v2 (``render(..., surface=...)``) draw with a second program (``textures``, compiled on
first use; the v1 program is untouched): per-pixel procedural textures evaluated in object space
(wood rings about the part's long axis, a fabric weave, leather grain, brushed metal), a highlight
per material, and a per-object ``exposure``.

moderngl on EGL runs without a display (Mesa's llvmpipe on CPUs); where no backend can be created,
``Renderer()`` raises ``RenderBackendError`` saying what was tried and how to fix it.
"""

from __future__ import annotations

import numpy as np

from volt3d.data.camera import Camera

from .textures import SCENE_V2_FS, SCENE_V2_VS

NEAR, FAR = 0.05, 20.0
MAX_VIEWS = 24
ATLAS_COLS = 6

_SCENE_VS = """
#version 330
uniform mat4 mvp[MAX_VIEWS];
uniform mat4 view[MAX_VIEWS];
uniform vec3 up[MAX_VIEWS];
uniform vec2 atlas_px;
uniform float pitch;
uniform float gutter;
uniform float tile_px;
in vec3 in_pos;
in vec3 in_normal;
in vec3 in_color;
out vec3 v_pos;
out vec3 v_normal;
out vec3 v_color;
flat out vec3 v_up;
flat out vec2 v_lo;
void main() {
    int k = gl_InstanceID;
    vec2 lo = vec2(float(k % COLS), float(k / COLS)) * pitch + gutter;
    vec4 clip = mvp[k] * vec4(in_pos, 1.0);
    // Map the view's NDC square onto its tile [lo, lo + tile_px) of the atlas (in pixels).
    vec2 scale = tile_px / atlas_px;
    clip.xy = clip.xy * scale + clip.w * ((2.0 * lo + tile_px) / atlas_px - 1.0);
    gl_Position = clip;
    v_pos = (view[k] * vec4(in_pos, 1.0)).xyz;
    v_normal = mat3(view[k]) * in_normal;
    v_color = in_color;
    v_up = up[k];
    v_lo = lo;
}
"""

_SCENE_FS = """
#version 330
uniform vec3 key_dir;
uniform vec3 fill_dir;
uniform float tile_px;
in vec3 v_pos;
in vec3 v_normal;
in vec3 v_color;
flat in vec3 v_up;
flat in vec2 v_lo;
out vec4 f_color;
void main() {
    vec2 local = gl_FragCoord.xy - v_lo;
    if (any(lessThan(local, vec2(0.0))) || any(greaterThanEqual(local, vec2(tile_px)))) discard;
    vec3 n = normalize(v_normal);
    vec3 v = normalize(-v_pos);
    if (dot(n, v) < 0.0) n = -n;
    float key = max(dot(n, key_dir), 0.0);
    float fill = max(dot(n, fill_dir), 0.0);
    float hemi = 0.5 + 0.5 * dot(n, v_up);
    vec3 h = normalize(key_dir + v);
    float spec = pow(max(dot(n, h), 0.0), 20.0);
    vec3 c = v_color * (0.55 + 0.3 * hemi + 0.75 * key + 0.2 * fill) + vec3(0.25 * spec);
    f_color = vec4(clamp(c, 0.0, 1.0), 1.0);
}
"""

_QUAD_VS = """
#version 330
in vec2 in_pos;
void main() { gl_Position = vec4(in_pos, 0.0, 1.0); }
"""

_DOWN_FS = """
#version 330
uniform sampler2D hi;
uniform int size;
uniform float pitch;
uniform float gutter;
const int ss = SUPERSAMPLE;
const int spread = SPREAD;
const int width = ss + 2 * spread;
out vec4 f_color;
void main() {
    // Box filter over width x width supersamples centred on this pixel, one bilinear fetch per
    // 2 x 2 (or 2 x 1, 1 x 1 at an odd edge) block. The background is (0, 0, 0, 0) and the object
    // opaque, so the average is premultiplied colour and coverage.
    ivec2 px = ivec2(gl_FragCoord.xy);
    ivec2 tile = px / size;
    vec2 origin = vec2(tile) * pitch + gutter + vec2(px - tile * size) * float(ss) - float(spread);
    vec2 texel = 1.0 / vec2(textureSize(hi, 0));
    vec4 acc = vec4(0.0);
    for (int j = 0; j < width; j += 2) {
        float hy = float(min(2, width - j));
        for (int i = 0; i < width; i += 2) {
            float hx = float(min(2, width - i));
            acc += texture(hi, (origin + vec2(float(i) + 0.5 * hx, float(j) + 0.5 * hy)) * texel) * (hx * hy);
        }
    }
    acc /= float(width * width);
    vec3 rgb = acc.a > 0.0 ? acc.rgb / acc.a : vec3(0.0);
    f_color = acc.a < 0.5 / 255.0 ? vec4(0.0) : vec4(clamp(rgb, 0.0, 1.0), acc.a);
}
"""


class RenderBackendError(RuntimeError):
    """No OpenGL context could be created (no EGL/GLX driver, or moderngl missing)."""


def create_context():
    """A standalone moderngl context: EGL (headless) first, then the platform default."""
    try:
        import moderngl
    except ImportError as e:
        raise RenderBackendError(
            f"the procedural renderer needs moderngl ({e}); install volt3d's dependencies (make setup)"
        ) from None
    errors = []
    for kwargs in ({"backend": "egl"}, {}):
        try:
            return moderngl.create_standalone_context(require=330, **kwargs)
        except Exception as e:  # moderngl raises plain Exception subclasses per platform
            errors.append(f"{kwargs.get('backend', 'default')}: {e}")
    raise RenderBackendError(
        "no OpenGL 3.3 rendering backend available for the procedural renderer (tried "
        + "; ".join(errors)
        + "). On a headless Linux machine install Mesa's EGL and software rasteriser "
        "(apt-get install libegl1 libgl1-mesa-dri), or run where a GPU driver provides EGL."
    )


def gl_matrices(camera: Camera, image_size: int) -> tuple[np.ndarray, np.ndarray]:
    """(mvp, view) float32 (4, 4) row-major for an OpenCV-convention ``camera``.

    Image row v maps to NDC y = 2 v / S - 1, so GL's bottom-up rows are the image's top-down rows
    and the read-back buffer needs no flip.
    """
    K = camera.K * (image_size / camera.image_size)
    K[2, 2] = 1.0
    S = float(image_size)
    proj = np.array(
        [
            [2 * K[0, 0] / S, 0.0, 2 * K[0, 2] / S - 1, 0.0],
            [0.0, 2 * K[1, 1] / S, 2 * K[1, 2] / S - 1, 0.0],
            [0.0, 0.0, (FAR + NEAR) / (FAR - NEAR), -2 * FAR * NEAR / (FAR - NEAR)],
            [0.0, 0.0, 1.0, 0.0],
        ]
    )
    view = np.eye(4)
    view[:3, :3], view[:3, 3] = camera.R, camera.t
    return (proj @ view).astype(np.float32), view.astype(np.float32)


def _normed(v) -> tuple[float, float, float]:
    v = np.asarray(v, dtype=np.float64)
    return tuple(float(x) for x in v / np.linalg.norm(v))


class Renderer:
    """Renders meshes into (V, S, S, 4) uint8 RGBA with one GL context (one per process).

    image_size: S (137 for R2N2). supersample: rendering scale. spread: extra supersamples on each
    side of a pixel's filter box (0: a one-pixel box). Defaults match the real renders' edges.
    """

    def __init__(self, image_size: int = 137, supersample: int = 2, spread: int = 1):
        import moderngl

        if supersample < 1 or spread < 0:
            raise ValueError(f"need supersample >= 1 and spread >= 0, found {supersample}, {spread}")
        self.ctx = create_context()
        self.scene_v2 = None
        self.size, self.ss = image_size, supersample
        self.cols, self.rows = ATLAS_COLS, -(-MAX_VIEWS // ATLAS_COLS)
        tile = image_size * supersample
        gutter = spread + 1
        pitch = tile + 2 * gutter
        atlas = (self.cols * pitch, self.rows * pitch)
        with self.ctx:
            vs = _SCENE_VS.replace("MAX_VIEWS", str(MAX_VIEWS)).replace("COLS", str(self.cols))
            self.scene = self.ctx.program(vertex_shader=vs, fragment_shader=_SCENE_FS)
            fs = _DOWN_FS.replace("SUPERSAMPLE", str(supersample)).replace("SPREAD", str(spread))
            self.down = self.ctx.program(vertex_shader=_QUAD_VS, fragment_shader=fs)
            self.hi_tex = self.ctx.texture(atlas, 4)
            self.hi_tex.filter = (moderngl.LINEAR, moderngl.LINEAR)
            self.hi_fbo = self.ctx.framebuffer([self.hi_tex], self.ctx.depth_renderbuffer(atlas))
            self.lo_fbo = self.ctx.framebuffer(
                [self.ctx.renderbuffer((self.cols * image_size, self.rows * image_size), 4)]
            )
            quad = self.ctx.buffer(np.array([-1, -1, 3, -1, -1, 3], dtype=np.float32).tobytes())
            self.quad = self.ctx.vertex_array(self.down, [(quad, "2f", "in_pos")])
            self.down["hi"], self.down["size"] = 0, image_size
            self.down["pitch"], self.down["gutter"] = float(pitch), float(gutter)
            self.scene["atlas_px"] = tuple(float(a) for a in atlas)
            self.scene["pitch"], self.scene["gutter"], self.scene["tile_px"] = (
                float(pitch),
                float(gutter),
                float(tile),
            )
            # Light directions in camera coordinates (x right, y down, z forward): the key from
            # above, left and behind the camera, the fill from the right; world +Y is set per view.
            self.scene["key_dir"] = _normed([-0.35, -0.8, -0.5])
            self.scene["fill_dir"] = _normed([0.7, -0.1, -0.6])

    def _program_v2(self):
        """The materials-v2 scene program, with the same atlas and lights as the v1 one."""
        if self.scene_v2 is None:
            vs = SCENE_V2_VS.replace("MAX_VIEWS", str(MAX_VIEWS)).replace("COLS", str(self.cols))
            prog = self.ctx.program(vertex_shader=vs, fragment_shader=SCENE_V2_FS)
            for name in ("atlas_px", "pitch", "gutter", "tile_px", "key_dir", "fill_dir"):
                prog[name].value = self.scene[name].value
            self.scene_v2 = prog
        return self.scene_v2

    def render(
        self,
        mesh: tuple[np.ndarray, ...],
        cameras: list[Camera],
        surface: np.ndarray | None = None,
        exposure: float = 1.0,
    ) -> np.ndarray:
        """mesh: (vertices (V, 3), normals (V, 3), colours (V, 3), faces (F, 3)); one image per camera.
        surface: None (flat colours, materials v1) or (V, SURFACE_FLOATS) per-vertex attributes of
        ``materials.Surface`` (materials v2, drawn with ``exposure``).

        Returns uint8 (len(cameras), S, S, 4); more than ``MAX_VIEWS`` cameras are drawn in batches.
        """
        if len(cameras) > MAX_VIEWS:
            chunks = [cameras[i : i + MAX_VIEWS] for i in range(0, len(cameras), MAX_VIEWS)]
            return np.concatenate([self.render(mesh, chunk, surface, exposure) for chunk in chunks])
        with self.ctx:
            return self._render(mesh, cameras, surface, exposure)

    def _render(
        self, mesh: tuple[np.ndarray, ...], cameras: list[Camera], surface=None, exposure: float = 1.0
    ) -> np.ndarray:
        import moderngl

        verts, normals, colours, faces = mesh
        if surface is None:
            scene, layout = self.scene, [("3f 3f 3f", "in_pos", "in_normal", "in_color")]
            columns = [verts, normals, colours]
        else:
            from .materials import SURFACE_FLOATS

            if surface.shape != (verts.shape[0], SURFACE_FLOATS):
                expected = (verts.shape[0], SURFACE_FLOATS)
                raise ValueError(f"surface attributes must be {expected}, found {surface.shape}")
            scene = self._program_v2()
            scene["exposure"].value = float(exposure)
            layout = [("3f 3f 3f 3f 4f 3f 3f", "in_pos", "in_normal", "in_color", "in_color2", "in_mat",
                       "in_axis", "in_offset")]
            columns = [verts, normals, colours, surface]
        data = np.concatenate(columns, axis=1)[np.asarray(faces).ravel()].astype(np.float32)
        mvps = np.zeros((MAX_VIEWS, 4, 4), dtype=np.float32)
        views = np.zeros((MAX_VIEWS, 4, 4), dtype=np.float32)
        ups = np.zeros((MAX_VIEWS, 3), dtype=np.float32)
        for k, cam in enumerate(cameras):
            mvps[k], views[k] = gl_matrices(cam, self.size)
            ups[k] = cam.R @ np.array([0.0, 1.0, 0.0])
        scene["mvp"].write(np.ascontiguousarray(mvps.transpose(0, 2, 1)).tobytes())
        scene["view"].write(np.ascontiguousarray(views.transpose(0, 2, 1)).tobytes())
        scene["up"].write(ups.tobytes())
        vbo = self.ctx.buffer(data.tobytes())
        vao = self.ctx.vertex_array(scene, [(vbo, *layout[0])])
        self.hi_fbo.use()
        self.hi_fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        self.ctx.enable(moderngl.DEPTH_TEST)
        vao.render(moderngl.TRIANGLES, instances=len(cameras))
        self.ctx.disable(moderngl.DEPTH_TEST)
        self.lo_fbo.use()
        self.hi_tex.use(0)
        self.quad.render(moderngl.TRIANGLES)
        raw = self.lo_fbo.read(components=4)
        vao.release()
        vbo.release()
        S = self.size
        atlas = np.frombuffer(raw, dtype=np.uint8).reshape(self.rows, S, self.cols, S, 4)
        return atlas.transpose(0, 2, 1, 3, 4).reshape(-1, S, S, 4)[: len(cameras)].copy()

    def release(self) -> None:
        self.ctx.release()


def render_shape(renderer: Renderer, shape, cameras: list[Camera]) -> np.ndarray:
    """``renderer.render`` of a procedural ``Shape`` (``.shapes``) with its materials, v1 or v2."""
    if shape.surfaces is None:
        return renderer.render(shape.mesh(), cameras)
    return renderer.render(shape.mesh(), cameras, shape.surface_attributes(), shape.exposure)
