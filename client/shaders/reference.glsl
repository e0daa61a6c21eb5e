// The reference frame as the warp passes read it: the words of common/packed_frame.py
// (docs/protocol.md "Words"), uploaded once per received frame into integer textures and
// decoded where they are used. texelFetch from textures is about three times as fast as
// storage-buffer loads on llvmpipe, and one fetch of the geometry texture gives a texel's
// position, normal and reflected point (the passes are bound by these gathers).
//
// ref_geometry (RGBA32UI): depth word, reflection normal codes, reflected distance word,
//   id flags (object id + 1 in bits 0..23, bit 30 reflective, bit 31 escaped);
// ref_colors (RG32UI): diffuse colour word, reflected colour word;
// ref_shading (R32UI): shading normal codes (bound only with SHADING_NORMALS, i.e. when the
//   reflection normals were smoothed; otherwise they are the shading normals);
// ref_reflectivity (R32F, one row): k of id + 1 (texel 0: background, 0);
// ref_hits (RGBA32F): the reflected point of each texel, decoded once per received frame
//   (warp_unpack.glsl): xyz, w = 1 hit, 0 escaped (a direction), -1 the texel does not reflect.

uniform usampler2D ref_geometry;
uniform usampler2D ref_colors;
uniform usampler2D ref_shading;
uniform sampler2D ref_reflectivity;
uniform sampler2D ref_hits;
uniform ivec2 ref_size;
// Primary rays of the reference, as the server traced them (server/shaders/raytrace.glsl):
// normalize(ref_forward + ndc.x * ref_right + ndc.y * ref_up) from ref_eye.
uniform vec3 ref_eye;
uniform vec3 ref_forward;
uniform vec3 ref_right;
uniform vec3 ref_up;
uniform vec2 ref_pixel;        // 2 / ref_size: NDC per reference pixel
uniform float normal_scale;    // 2 / (2^bits - 1) of the octahedral codes
uniform float color_scale;     // 1 / (2^bits - 1) of the colour codes
// Distance words (defines, so that no pass carries both decodings): DEPTH_LOG_WORDS /
// DISTANCE_LOG_WORDS for codes of the logarithm (lossy), else float32 bits shifted down.
uniform float depth_step;
uniform float distance_step;
uniform int depth_shift;
uniform int distance_shift;

// ID_MASK, REFLECTIVE_BIT and ESCAPED_BIT come as defines from Python (common/packed_frame.py,
// word_defines), where the word formats are declared.

uvec4 geometry_at(ivec2 texel) { return texelFetch(ref_geometry, texel, 0); }
uvec2 colors_at(ivec2 texel) { return texelFetch(ref_colors, texel, 0).rg; }
vec4 hit_at(ivec2 texel) { return texelFetch(ref_hits, texel, 0); }
ivec2 texel_of(uint index) { return ivec2(int(index) % ref_size.x, int(index) / ref_size.x); }

bool is_background(uvec4 g) { return (g.w & ID_MASK) == 0u; }
bool reflects(uvec4 g) { return (g.w & REFLECTIVE_BIT) != 0u; }
bool escaped(uvec4 g) { return (g.w & ESCAPED_BIT) != 0u; }

float reflectivity(uvec4 g) {
    return texelFetch(ref_reflectivity, ivec2(int(g.w & ID_MASK), 0), 0).r;
}

vec3 ref_ray(ivec2 texel) {
    vec2 ndc = (vec2(texel) + 0.5) * ref_pixel - 1.0;
    precise vec3 ray = ref_forward + ndc.x * ref_right - ndc.y * ref_up;  // row 0 on top
    return normalize(ray);
}

float depth_of(uint word) {
#if defined DEPTH_LOG_WORDS
    return exp(float(int(word)) * depth_step);
#else
    return uintBitsToFloat(word << depth_shift);
#endif
}

float distance_of(uint word) {
#if defined DISTANCE_LOG_WORDS
    return exp(float(int(word)) * distance_step);
#else
    return uintBitsToFloat(word << distance_shift);
#endif
}

// Codes go through int: unsigned-to-float conversions cost several instructions on CPUs
// without them (llvmpipe on AVX2), and every field here is below 2^24.
vec3 word_normal(uint codes) {
    vec2 uv = vec2(float(int(codes & 0xFFFFu)), float(int(codes >> 16))) * normal_scale - 1.0;
    float z = 1.0 - abs(uv.x) - abs(uv.y);
    float fold = max(-z, 0.0);
    uv -= vec2(uv.x >= 0.0 ? fold : -fold, uv.y >= 0.0 ? fold : -fold);
    return normalize(vec3(uv, z));
}

vec3 word_color(uint word) {
    vec3 codes = vec3(float(int(word & 0xFFu)), float(int((word >> 8) & 0xFFu)),
                      float(int((word >> 16) & 0xFFu)));
    return codes * ldexp(color_scale, int(word >> 24));
}

// The primary hit of a texel, or its ray direction on background (w = 0).
vec4 texel_position(uvec4 g, ivec2 texel) {
    vec3 ray = ref_ray(texel);
    if (is_background(g)) return vec4(ray, 0.0);
    precise vec3 point = ref_eye + depth_of(g.x) * ray;
    return vec4(point, 1.0);
}

// The reflected hit of a reflective texel (w = 1), its direction where the reflection
// escaped (w = 0); `position` is the texel's primary hit.
vec4 reflected_point(uvec4 g, ivec2 texel, vec3 position) {
    vec3 r = reflect(ref_ray(texel), word_normal(g.y));  // unit: both are unit vectors
    if (escaped(g)) return vec4(r, 0.0);
    precise vec3 point = position + distance_of(g.z) * r;
    return vec4(point, 1.0);
}

vec3 diffuse_color(uvec2 c) { return word_color(c.x); }
vec3 reflected_color_of(uvec2 c) { return word_color(c.y); }

#if defined SHADING_NORMALS
vec3 shading_normal(ivec2 texel, uvec4 g) { return word_normal(texelFetch(ref_shading, texel, 0).r); }
#else
vec3 shading_normal(ivec2 texel, uvec4 g) { return word_normal(g.y); }
#endif

#if defined HAS_GLASS
// Scenes with glass (docs/layers.md "Refraction"):
// ref_glass (RGBA32UI): refracted colour word, exit distance word, exit direction codes,
//   refracted distance word (zero where the primary hit is not transmissive);
// ref_glass_table (RGBA32F, one row): transmission, ior, thin (1: a sheet) of id + 1;
// ref_exits, ref_ends (RGBA32F): per transmissive texel, decoded once per received frame
//   (warp_unpack_glass.glsl), where its light leaves the glass (w = 1) and where that ray ends
//   (w = 1) or its direction (w = 0), 2 added to the end's w where the path is unfolded;
//   w = -1 for texels the refraction search must not match (held, not glass);
// ref_exit_normals (RGBA32F): a solid's outward normal at the exit (w = 1, else -1);
// ref_seen_ends (RGBA32F): the diffuse colour the reference sees at the end, where it sees
//   that end directly (w = 1, else -1; never for unfolded ends).
// TRANSMISSIVE_BIT, THROUGH_ESCAPED_BIT, HELD_BIT, UNFOLDED_BIT: defines from
// common/packed_frame.py.
uniform usampler2D ref_glass;
uniform sampler2D ref_glass_table;
uniform sampler2D ref_exits;
uniform sampler2D ref_ends;
uniform sampler2D ref_exit_normals;
uniform sampler2D ref_seen_ends;

bool transmissive(uvec4 g) { return (g.w & TRANSMISSIVE_BIT) != 0u; }
bool held(uvec4 g) { return (g.w & HELD_BIT) != 0u; }
bool unfolded(uvec4 g) { return (g.w & UNFOLDED_BIT) != 0u; }
vec4 glass_material(uvec4 g) {
    return texelFetch(ref_glass_table, ivec2(int(g.w & ID_MASK), 0), 0);
}
uvec4 glass_at(ivec2 texel) { return texelFetch(ref_glass, texel, 0); }
vec3 refracted_color_at(ivec2 texel) { return word_color(glass_at(texel).x); }

#include "../../common/shaders/fresnel.glsl"

// The stored path of a transmissive texel: where its light leaves the glass and where the
// ray it leaves along ends (w = 1) or its direction (w = 0). A thin sheet's light leaves
// where it enters, unbent; a solid's after the first inside segment, along the refraction of
// the texel's ray by its normal.
void glass_path(ivec2 texel, uvec4 g, out vec4 exit_point, out vec4 end) {
    uvec4 words = glass_at(texel);
    vec4 material = glass_material(g);
    vec3 ray = ref_ray(texel);
    precise vec3 surface = ref_eye + depth_of(g.x) * ray;
    vec3 exit_dir = word_normal(words.z);
    exit_point = vec4(surface, 1.0);
    if (material.z < 0.5) {
        vec3 inside = refract(ray, shading_normal(texel, g), 1.0 / material.y);
        precise vec3 leaving = surface + distance_of(words.y) * inside;
        exit_point.xyz = leaving;
    }
    if ((g.w & THROUGH_ESCAPED_BIT) != 0u) {
        end = vec4(exit_dir, 0.0);
    } else {
        precise vec3 last = exit_point.xyz + distance_of(words.w) * exit_dir;
        end = vec4(last, 1.0);
    }
}

// The outward normal at a solid's stored exit, from the stored inside direction and the
// stored leaving one: ior * inside_stored - leaving_stored lies along it (Snell's law, vector
// form).
vec3 exit_normal(vec3 inside_stored, vec3 leaving_stored, float ior) {
    return normalize(ior * inside_stored - leaving_stored);
}

// Reference texel coordinates of a world point (texel centres at whole numbers).
vec2 reference_texel_coords(vec3 point) {
    vec3 q = point - ref_eye;
    float depth = dot(q, ref_forward) / dot(ref_forward, ref_forward);
    vec2 ndc = vec2(dot(q, ref_right) / dot(ref_right, ref_right),
                    -dot(q, ref_up) / dot(ref_up, ref_up)) / depth;
    return (ndc + 1.0) / ref_pixel - 0.5;
}

// The diffuse colour the reference sees at `point`, bilinear over the texels around its
// projection whose primary hit is that point (within a share of its distance); false where
// the reference does not see it (hidden, outside the image, glass). warp_unpack_glass.glsl
// keeps it for every texel's end (ref_seen_ends), warp_glass.glsl looks up the ends it finds.
bool seen_in_reference(vec3 point, out vec3 color) {
    vec2 coords = reference_texel_coords(point);
    ivec2 base = ivec2(floor(coords));
    vec2 f = coords - vec2(base);
    float tolerance = 0.01 * distance(point, ref_eye);
    color = vec3(0.0);
    float total = 0.0;
    for (int j = 0; j < 2; ++j) {
        for (int i = 0; i < 2; ++i) {
            ivec2 texel = base + ivec2(i, j);
            if (any(lessThan(texel, ivec2(0))) || any(greaterThanEqual(texel, ref_size))) continue;
            uvec4 other = geometry_at(texel);
            if (is_background(other) || transmissive(other)) continue;
            if (distance(texel_position(other, texel).xyz, point) > tolerance) continue;
            float w = (i == 1 ? f.x : 1.0 - f.x) * (j == 1 ? f.y : 1.0 - f.y);
            color += w * diffuse_color(colors_at(texel));
            total += w;
        }
    }
    if (total < 0.5) return false;
    color /= total;
    return true;
}

// How far `point` lies behind the surface the reference sees at its texel (negative: in
// front), and that texel's words.
float behind_seen(vec3 point, out uvec4 g) {
    ivec2 texel = clamp(ivec2(floor(reference_texel_coords(point) + 0.5)), ivec2(0), ref_size - 1);
    g = geometry_at(texel);
    return distance(point, ref_eye) - depth_of(g.x);
}

// Where the ray from `origin` along unit `dir`, leaving the glass object `own`, first passes
// behind a surface the reference sees directly (`reach` along the ray), and the diffuse
// colour the reference sees there (seen_in_reference). Eight samples, each 2.37 times as far
// as the last, from 1/50 of the origin's distance to the reference eye out to 8.4 times it;
// the step that passes behind a surface is halved twice, then the ray met on the tangent
// plane of the texel it passes behind. False where the ray leaves the reference's view
// first, passes behind nothing but sky and `own` (whose glass hides what lies behind it from
// the reference: a concave glass the ray meets again is not seen), behind other glass (it may
// end on it), or where the reference does not see the point met. A surface the ray passes
// far behind (more than the step and 2 % of its distance) is an edge it went behind: the
// march goes on.
const int MARCH_STEPS = 8;
const float MARCH_GROWTH = 2.3714;  // 1000^(1/8)
bool seen_along(vec3 origin, vec3 dir, uint own, out vec3 color, out float reach) {
    color = vec3(0.0);
    reach = 0.0;
    float t = 0.02 * distance(origin, ref_eye);
    float t_before = 0.0;
    for (int k = 0; k < MARCH_STEPS; ++k, t_before = t, t *= MARCH_GROWTH) {
        vec3 p = origin + t * dir;
        vec2 coords = reference_texel_coords(p);
        if (dot(p - ref_eye, ref_forward) <= 0.0 || any(lessThan(coords, vec2(-0.5)))
            || any(greaterThanEqual(coords, vec2(ref_size) - 0.5))) return false;
        uvec4 g = geometry_at(ivec2(floor(coords + 0.5)));
        float behind = distance(p, ref_eye) - depth_of(g.x);
        if (transmissive(g) && behind >= 0.0 && (g.w & ID_MASK) != own) return false;
        if (is_background(g) || transmissive(g) || behind < 0.0
            || behind > 0.02 * depth_of(g.x) + (t - t_before)) continue;
        float near = t_before;
        float far = t;
        for (int i = 0; i < 2; ++i) {
            float mid = 0.5 * (near + far);
            uvec4 h;
            float b = behind_seen(origin + mid * dir, h);
            bool passed = !is_background(h) && !transmissive(h) && b >= 0.0;
            far = passed ? mid : far;
            near = passed ? near : mid;
        }
        vec3 q = origin + far * dir;
        ivec2 at = clamp(ivec2(floor(reference_texel_coords(q) + 0.5)), ivec2(0), ref_size - 1);
        uvec4 h = geometry_at(at);
        vec3 n = shading_normal(at, h);
        float across = dot(n, dir);
        if (abs(across) > 1e-4) {  // no nearer than the last point in front
            float s = dot(n, texel_position(h, at).xyz - origin) / across;
            far = clamp(s, near, 2.0 * far - near);
        }
        reach = far;
        return seen_in_reference(origin + far * dir, color);
    }
    return false;
}

// The reference composite's glass share at a texel (docs/scenes.md "Glass"), seen from the
// reference eye: `opaque` mixed with Fresnel's split of reflected and refracted light.
vec3 glass_composite(ivec2 texel, uvec4 g, vec3 opaque, vec3 reflected) {
    vec4 material = glass_material(g);
    float f = fresnel(-dot(ref_ray(texel), shading_normal(texel, g)), 1.0, material.y);
    return mix(opaque, mix(refracted_color_at(texel), reflected, f), material.x);
}
#endif
