"""The GLSL programs of the offscreen renderer (`renderer.py`): the shaded main pass and the silhouette pass.

Both vertex shaders place a model vertex as `R (scale p) + t` in the OpenCV camera frame (mm) and project it
with `u_proj` (built from K by `projection.projection_from_intrinsics`). The main pass writes three
attachments: sRGB colour, camera-Z depth in mm and the instance id; the silhouette pass writes 1 where the
mesh covers a pixel.
"""

from __future__ import annotations

MAX_LIGHTS = 4  # lights per frame; the fragment shader's uniform arrays have this size

MAIN_VERTEX = """
#version 330
uniform mat3 u_R;
uniform vec3 u_t;
uniform float u_scale;
uniform mat4 u_proj;
in vec3 in_pos;
in vec3 in_normal;
in vec3 in_color;
in vec2 in_uv;
out vec3 v_cam;
out vec3 v_normal;
out vec3 v_color;
out vec2 v_uv;
void main() {
    vec3 p = u_R * (u_scale * in_pos) + u_t;
    v_cam = p;
    v_normal = u_R * in_normal;
    v_color = in_color;
    v_uv = in_uv;
    gl_Position = u_proj * vec4(p, 1.0);
}
"""

# Shading happens in linear light: vertex colours and textures are sRGB-encoded like a photograph, decoded
# here, lit (Lambert + Blinn-Phong per light, linear light colours) and encoded again for the 8-bit target.
# The sRGB curve is taken as a pure gamma of 2 (square and square root): within a few grey levels of the
# exact curve, and several times cheaper than pow() on a CPU rasteriser.
MAIN_FRAGMENT = """
#version 330
#define MAX_LIGHTS @MAX_LIGHTS@
uniform int u_num_lights;
uniform vec4 u_light[MAX_LIGHTS];        // xyz: direction towards the light (w = 0) or position in mm (w = 1)
uniform vec3 u_light_color[MAX_LIGHTS];  // linear intensity per channel
uniform vec3 u_ambient;
uniform vec3 u_tint;
uniform float u_diffuse;
uniform float u_specular;
uniform float u_shininess;
uniform float u_exposure;
uniform bool u_textured;
uniform vec2 u_uv_scale;
uniform sampler2D u_texture;
uniform uint u_instance;
in vec3 v_cam;
in vec3 v_normal;
in vec3 v_color;
in vec2 v_uv;
layout(location = 0) out vec4 out_color;
layout(location = 1) out float out_depth;
layout(location = 2) out uint out_instance;
vec3 to_linear(vec3 c) { return c * c; }
vec3 to_srgb(vec3 c) { return sqrt(clamp(c, 0.0, 1.0)); }
void main() {
    vec3 n = normalize(v_normal);
    vec3 view = normalize(-v_cam);
    if (dot(n, view) < 0.0) n = -n;   // scans are not always consistently oriented
    vec3 albedo = v_color;
    if (u_textured) {
        vec2 st = v_uv * u_uv_scale;
        albedo *= texture(u_texture, vec2(st.x, 1.0 - st.y)).rgb;  // uv origin bottom-left, rows top-down
    }
    albedo = to_linear(albedo * u_tint);
    vec3 rgb = albedo * u_ambient;
    for (int k = 0; k < u_num_lights; ++k) {
        vec3 l = u_light[k].xyz;
        float falloff = 1.0;
        if (u_light[k].w > 0.5) {
            vec3 d = l - v_cam;
            float dist = length(d);
            l = d / max(dist, 1e-3);
            falloff = 1.0 / (1.0 + pow(dist / 1000.0, 2.0));  // mild inverse-square beyond one metre
        }
        float lambert = max(dot(n, l), 0.0);
        vec3 halfway = normalize(l + view);
        float spec = pow(max(dot(n, halfway), 0.0), u_shininess) * step(0.0, lambert);
        rgb += falloff * u_light_color[k] * (u_diffuse * lambert * albedo + u_specular * spec);
    }
    out_color = vec4(to_srgb(u_exposure * rgb), 1.0);
    out_depth = v_cam.z;
    out_instance = u_instance;
}
""".replace("@MAX_LIGHTS@", str(MAX_LIGHTS))

MASK_VERTEX = """
#version 330
uniform mat3 u_R;
uniform vec3 u_t;
uniform float u_scale;
uniform mat4 u_proj;
in vec3 in_pos;
void main() {
    gl_Position = u_proj * vec4(u_R * (u_scale * in_pos) + u_t, 1.0);
}
"""

MASK_FRAGMENT = """
#version 330
layout(location = 0) out uint out_mask;
void main() { out_mask = 1u; }
"""
