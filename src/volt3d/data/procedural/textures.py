"""GLSL of materials v2: the textured scene program that ``render.Renderer`` draws v2 surfaces with.

The vertex shader is v1's (``render._SCENE_VS``) with the ``materials.Surface`` attributes passed
through. The fragment shader evaluates a texture per pixel from the object-space position (so every
view sees the same surface) and lights it as v1 does (key + fill + hemispheric ambient; a little
less ambient and more key light, for the real renders' wider spread of grey inside an object), with
the material's own Blinn-Phong highlight and the object's ``exposure``. Kinds (``materials.KINDS``):
0 plain, 1 wood (rings about the part's long axis, warped by noise, with streaks along the grain),
2 fabric (a weave on the plane facing the surface), 3 leather (fine grain and broad mottle),
4 brushed metal (noise stretched along the axis). The noise is value noise on an arithmetic hash,
written here because GLSL has none built in.
"""

SCENE_V2_VS = """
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
in vec3 in_color2;
in vec4 in_mat;
in vec3 in_axis;
in vec3 in_offset;
out vec3 v_pos;
out vec3 v_normal;
out vec3 v_obj;
out vec3 v_obj_normal;
out vec3 v_color;
flat out vec3 v_color2;
flat out vec4 v_mat;
flat out vec3 v_axis;
flat out vec3 v_offset;
flat out vec3 v_up;
flat out vec2 v_lo;
void main() {
    int k = gl_InstanceID;
    vec2 lo = vec2(float(k % COLS), float(k / COLS)) * pitch + gutter;
    vec4 clip = mvp[k] * vec4(in_pos, 1.0);
    vec2 scale = tile_px / atlas_px;
    clip.xy = clip.xy * scale + clip.w * ((2.0 * lo + tile_px) / atlas_px - 1.0);
    gl_Position = clip;
    v_pos = (view[k] * vec4(in_pos, 1.0)).xyz;
    v_normal = mat3(view[k]) * in_normal;
    v_obj = in_pos;
    v_obj_normal = in_normal;
    v_color = in_color;
    v_color2 = in_color2;
    v_mat = in_mat;
    v_axis = in_axis;
    v_offset = in_offset;
    v_up = up[k];
    v_lo = lo;
}
"""

# Textures are functions of the object-space position, so every view sees the same surface.
SCENE_V2_FS = """
#version 330
uniform vec3 key_dir;
uniform vec3 fill_dir;
uniform float tile_px;
uniform float exposure;
in vec3 v_pos;
in vec3 v_normal;
in vec3 v_obj;
in vec3 v_obj_normal;
in vec3 v_color;
flat in vec3 v_color2;
flat in vec4 v_mat;
flat in vec3 v_axis;
flat in vec3 v_offset;
flat in vec3 v_up;
flat in vec2 v_lo;
out vec4 f_color;
float hash(vec3 p) {
    p = fract(p * 0.3183099 + 0.1);
    p *= 17.0;
    return fract(p.x * p.y * p.z * (p.x + p.y + p.z));
}
float noise(vec3 x) {
    vec3 i = floor(x);
    vec3 f = fract(x);
    f = f * f * (3.0 - 2.0 * f);
    return mix(mix(mix(hash(i), hash(i + vec3(1, 0, 0)), f.x),
                   mix(hash(i + vec3(0, 1, 0)), hash(i + vec3(1, 1, 0)), f.x), f.y),
               mix(mix(hash(i + vec3(0, 0, 1)), hash(i + vec3(1, 0, 1)), f.x),
                   mix(hash(i + vec3(0, 1, 1)), hash(i + vec3(1, 1, 1)), f.x), f.y), f.z);
}
float fbm(vec3 x) {
    return (0.5 * noise(x) + 0.25 * noise(2.03 * x) + 0.125 * noise(4.01 * x)) / 0.875;
}
vec3 albedo() {
    int kind = int(v_mat.x + 0.5);
    float freq = v_mat.y;
    vec3 p = v_obj + v_offset;
    vec3 a = v_axis;
    float along = dot(p, a);
    vec3 across = p - along * a;
    if (kind == 1) {
        // Wood: growth rings about the grain axis, warped, with fine streaks along the grain.
        float ring = fract(length(across) * freq + 1.2 * fbm(p * 3.0));
        float late = smoothstep(0.5, 0.8, ring) * (1.0 - smoothstep(0.85, 1.0, ring));
        float streak = noise(across * freq * 4.0 + a * along * 1.5);
        return mix(v_color, v_color2, clamp(0.85 * late + 0.35 * streak, 0.0, 1.0));
    }
    if (kind == 2) {
        // Fabric: a weave on the plane facing the surface, with a faint mottle.
        vec3 n = abs(v_obj_normal);
        vec2 uv = n.x > max(n.y, n.z) ? p.yz : (n.y > n.z ? p.xz : p.xy);
        float weave = 0.5 + 0.5 * sin(uv.x * freq) * sin(uv.y * freq);
        return mix(v_color2, v_color, 0.55 + 0.45 * weave) * (0.9 + 0.2 * fbm(p * freq * 0.15));
    }
    if (kind == 3) {
        // Leather: fine grain and broad mottle.
        float grain = noise(p * freq);
        return mix(v_color, v_color2, 0.6 * fbm(p * 4.0)) * (0.88 + 0.24 * grain);
    }
    if (kind == 4) {
        // Brushed metal: noise stretched along the part's axis.
        return v_color * (0.9 + 0.2 * noise(across * freq * 3.0 + a * along * 0.5));
    }
    return v_color;
}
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
    float spec = v_mat.z * pow(max(dot(n, h), 0.0), v_mat.w);
    vec3 c = albedo() * exposure * (0.45 + 0.25 * hemi + 0.8 * key + 0.15 * fill) + vec3(spec);
    f_color = vec4(clamp(c, 0.0, 1.0), 1.0);
}
"""
