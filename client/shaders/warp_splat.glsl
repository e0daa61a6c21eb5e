#version 430
// Forward warp of the reference points to the display camera, as compute-shader splats.
// One invocation per reference pixel, in two passes that both project the pixel's points
// from its packed words (reference.glsl; recomputing is cheaper than storing and reloading
// them): the diffuse point (the primary hit, or a direction at infinity for background) and,
// for reflective pixels, the virtual image of its reflected hit,
// z = x - normalize(reflect(x - p, n)) * |x - p| (a direction if the reflection escaped).
// A diffuse point covers its footprint: the display box covered by the reference pixel's own
// square, mapped through the surface's tangent plane (for background: through the sky
// directions), at least the pixel nearest the projection and at most MAX_FOOTPRINT pixels
// from it, so magnified surfaces leave no cracks. Reflection splats only seed the reflection
// search, so they cover a single pixel.
// DEPTH_PASS: atomicMin of each point's depth key over its footprint (nearest wins).
// INDEX_PASS: where a point's key equals the stored key, atomicMin its reference index, so
//   equal keys (all background directions) resolve deterministically to the lowest index.
//
// Defines: LOCAL_X, LOCAL_Y, MAX_FOOTPRINT, WITH_REFLECTION, DEPTH_PASS or INDEX_PASS.

layout(local_size_x = LOCAL_X, local_size_y = LOCAL_Y) in;

#include "reference.glsl"

// Display targets, one uint per display pixel.
layout(std430, binding = DIFFUSE_DEPTH_BINDING) coherent buffer DiffuseDepth { uint diffuse_depth[]; };
layout(std430, binding = DIFFUSE_INDEX_BINDING) coherent buffer DiffuseIndex { uint diffuse_index[]; };
layout(std430, binding = REFLECTION_DEPTH_BINDING) coherent buffer ReflectionDepth { uint reflection_depth[]; };
layout(std430, binding = REFLECTION_INDEX_BINDING) coherent buffer ReflectionIndex { uint reflection_index[]; };

uniform ivec2 out_size;
uniform mat4 view_proj;      // display camera
uniform float near_w;        // smallest clip w accepted (the near plane)
// A reference pixel corner (column c, row r) has the world ray ray_origin + c ray_dx + r ray_dy
// (not normalised) and, as a point at infinity, the display clip coordinates
// clip_origin + c clip_dx + r clip_dy; clip_eye is the reference eye in display clip space.
uniform vec3 ray_origin;
uniform vec3 ray_dx;
uniform vec3 ray_dy;
uniform vec4 clip_origin;
uniform vec4 clip_dx;
uniform vec4 clip_dy;
uniform vec4 clip_eye;

const uint BACKGROUND_KEY = 0xFF000000u;  // behind every finite depth (float bits < 0x7F800000)

const uint NO_KEY = 0xFFFFFFFFu;

// Display pixel coordinates (centres at +0.5) of a homogeneous world point; false when it is
// behind the camera or far outside the view.
bool to_display(vec4 point, out vec2 pixel, out float depth) {
    vec4 clip = view_proj * point;
    bool in_front = point.w == 0.0 ? clip.w > 0.0 : clip.w > near_w;
    vec2 ndc = clip.xy / clip.w;
    pixel = vec2((ndc.x + 1.0) * 0.5 * float(out_size.x), (1.0 - ndc.y) * 0.5 * float(out_size.y));
    depth = clip.w;
    return in_front && all(lessThan(abs(ndc), vec2(4.0)));
}

vec4 virtual_image(vec4 position, vec4 reflected, vec3 n) {
    if (reflected.w == 0.0) return vec4(reflect(reflected.xyz, n), 0.0);
    vec3 to_hit = position.xyz - reflected.xyz;
    return vec4(position.xyz - normalize(reflect(to_hit, n)) * length(to_hit), 1.0);
}

bool clip_to_display(vec4 clip, bool at_infinity, out vec2 pixel) {
    vec2 ndc = clip.xy / clip.w;
    pixel = vec2((ndc.x + 1.0) * 0.5 * float(out_size.x), (1.0 - ndc.y) * 0.5 * float(out_size.y));
    return (at_infinity ? clip.w > 0.0 : clip.w > near_w) && all(lessThan(abs(ndc), vec2(4.0)));
}

// The display box covered by reference pixel `texel` around the projection `centre`: its
// four corners are intersected with the point's tangent plane (or taken at infinity for
// background) and projected; all linear in the corner coordinates, so no matrix per corner.
ivec4 footprint_box(ivec2 texel, vec4 point, vec3 normal, vec2 centre) {
    bool at_infinity = point.w == 0.0;
    float plane = dot(point.xyz - ref_eye, normal);
    vec3 n_dots = vec3(dot(ray_origin, normal), dot(ray_dx, normal), dot(ray_dy, normal));
    vec2 low = centre;
    vec2 high = centre;
    for (int k = 0; k < 4; ++k) {
        vec2 corner = vec2(texel) + vec2(float(k & 1), float(k >> 1));
        vec4 clip_ray = clip_origin + corner.x * clip_dx + corner.y * clip_dy;
        vec4 clip = clip_ray;
        if (!at_infinity) {
            float denominator = n_dots.x + corner.x * n_dots.y + corner.y * n_dots.z;
            float t = plane / denominator;
            if (!(abs(denominator) > 1e-9 && t > 0.0)) t = -1.0;
            clip = t > 0.0 ? clip_eye + t * clip_ray : vec4(0.0);
        }
        vec2 pixel;
        if (!clip_to_display(clip, at_infinity, pixel)) pixel = centre;  // do not grow toward it
        low = min(low, pixel);
        high = max(high, pixel);
    }
    low = max(low, centre - MAX_FOOTPRINT);
    high = min(high, centre + MAX_FOOTPRINT);
    ivec2 first = ivec2(ceil(low - 0.5));
    ivec2 last = ivec2(floor(high - 0.5));
    ivec2 nearest = ivec2(floor(centre));
    return ivec4(min(first, nearest), max(last, nearest));
}

// Where a point lands: its depth key (NO_KEY if it is not splatted) and display box.
uint splat_of(vec4 point, bool footprint, ivec2 texel, vec3 normal, out ivec4 box) {
    vec2 centre;
    float depth;
    if (!to_display(point, centre, depth)) return NO_KEY;
    ivec2 nearest = ivec2(floor(centre));
    box = footprint ? footprint_box(texel, point, normal, centre) : ivec4(nearest, nearest);
    box.xy = max(box.xy, ivec2(0));
    box.zw = min(box.zw, out_size - 1);
    if (any(greaterThan(box.xy, box.zw))) return NO_KEY;  // entirely outside the display
    return point.w == 0.0 ? BACKGROUND_KEY : floatBitsToUint(depth);
}

void splat(uint index, int target, uint key, ivec4 box) {
    for (int y = box.y; y <= box.w; ++y) {
        for (int x = box.x; x <= box.z; ++x) {
            int pixel = y * out_size.x + x;
  #if defined DEPTH_PASS
            if (target == 0) atomicMin(diffuse_depth[pixel], key);
            else atomicMin(reflection_depth[pixel], key);
  #else
            if (target == 0) {
                if (diffuse_depth[pixel] == key) atomicMin(diffuse_index[pixel], index);
            } else if (reflection_depth[pixel] == key) {
                atomicMin(reflection_index[pixel], index);
            }
  #endif
        }
    }
}

void main() {
    ivec2 texel = ivec2(gl_GlobalInvocationID.xy);
    if (any(greaterThanEqual(texel, ref_size))) return;
    uint index = uint(texel.y * ref_size.x + texel.x);
    uvec4 g = geometry_at(texel);
    vec4 position = texel_position(g, texel);
    vec3 normal = is_background(g) ? vec3(0.0) : word_normal(g.y);
    ivec4 box;
    uint key = splat_of(position, true, texel, normal, box);
    if (key != NO_KEY) splat(index, 0, key, box);
#if defined WITH_REFLECTION
    if (!reflects(g)) return;
    vec4 image = virtual_image(position, hit_at(texel), normal);
    key = splat_of(image, false, texel, normal, box);
    if (key != NO_KEY) splat(index, 1, key, box);
#endif
}
