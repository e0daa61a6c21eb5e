#version 430
// Forward warp of the reference points to the display camera, as compute-shader splats.
// One invocation per reference pixel. It splats two points: the diffuse point (the primary
// hit, or a direction at infinity for background) into the diffuse target, and, for
// reflective pixels, the virtual image of the reflected hit into the reflection target.
//
// DEPTH_PASS: atomicMin of a depth key over the point's footprint (nearest wins).
// INDEX_PASS: where a point's key equals the stored key, atomicMin of its reference index,
// so equal keys resolve deterministically to the lowest index.
//
// Footprint: a point covers the display pixels whose centres lie in a box around its
// projection with half-extents of half the distance to the projections of its 4 reference
// neighbours on the same surface (same object, continuous depth), at least half a pixel and
// at most MAX_FOOTPRINT pixels; so magnified surfaces leave no cracks.
// Defines: LOCAL_X, LOCAL_Y, MAX_FOOTPRINT, DEPTH_PASS or INDEX_PASS.

layout(local_size_x = LOCAL_X, local_size_y = LOCAL_Y) in;

// Reference layers, one vec4 per reference pixel, index row * width + column.
layout(std430, binding = 0) readonly buffer RefPosition { vec4 ref_position[]; };    // xyz, w: 1 point, 0 direction
layout(std430, binding = 1) readonly buffer RefNormal { vec4 ref_normal[]; };        // mirror normal, reflectivity
layout(std430, binding = 2) readonly buffer RefReflected { vec4 ref_reflected[]; };  // xyz, w: 1 point, 0 direction
layout(std430, binding = 3) readonly buffer RefDiffuse { vec4 ref_diffuse[]; };      // rgb, object id (-1)
// Display targets, one uint per display pixel.
layout(std430, binding = 8) coherent buffer DiffuseDepth { uint diffuse_depth[]; };
layout(std430, binding = 9) coherent buffer DiffuseIndex { uint diffuse_index[]; };
layout(std430, binding = 10) coherent buffer ReflectionDepth { uint reflection_depth[]; };
layout(std430, binding = 11) coherent buffer ReflectionIndex { uint reflection_index[]; };

uniform ivec2 ref_size;
uniform ivec2 out_size;
uniform mat4 view_proj;      // display camera
uniform float near_w;        // smallest clip w accepted (the near plane)
uniform float continuity;    // relative distance change still counted as one surface
uniform vec3 ref_eye;

const uint BACKGROUND_KEY = 0xFF000000u;  // behind every finite depth (float bits < 0x7F800000)

struct Splat {
    vec2 pixel;  // continuous display coordinates, pixel centres at +0.5
    uint key;
    bool valid;
};

Splat project_point(vec4 point) {
    vec4 clip = view_proj * point;
    Splat s;
    s.valid = point.w == 0.0 ? clip.w > 0.0 : clip.w > near_w;
    vec2 ndc = clip.xy / clip.w;
    s.pixel = vec2((ndc.x + 1.0) * 0.5 * float(out_size.x), (1.0 - ndc.y) * 0.5 * float(out_size.y));
    s.valid = s.valid && all(lessThan(abs(ndc), vec2(4.0)));  // far outside: no footprint
    s.key = point.w == 0.0 ? BACKGROUND_KEY : floatBitsToUint(clip.w);
    return s;
}

// The point a reference pixel splats into the diffuse or the reflection target: the virtual
// image z = x - normalize(reflect(x - p, n)) * |x - p| of the reflected hit p in the tangent
// plane at x, a direction when the reflection escaped.
vec4 splat_point(int index, bool reflection) {
    vec4 position = ref_position[index];
    if (!reflection) return position;
    vec4 reflected = ref_reflected[index];
    vec3 n = ref_normal[index].xyz;
    if (reflected.w == 0.0) return vec4(reflect(reflected.xyz, n), 0.0);
    vec3 to_hit = position.xyz - reflected.xyz;
    return vec4(position.xyz - normalize(reflect(to_hit, n)) * length(to_hit), 1.0);
}

bool participates(int index, bool reflection) {
    return reflection ? ref_normal[index].w > 0.0 : true;
}

// Same surface: same object, and both points at infinity or at continuous distances from
// the reference eye (for reflections: the distances of the virtual images).
bool connected(int a, int b, vec4 point_a, vec4 point_b) {
    if (ref_diffuse[a].w != ref_diffuse[b].w) return false;
    if (point_a.w == 0.0 || point_b.w == 0.0) return point_a.w == point_b.w;
    float distance_a = length(point_a.xyz - ref_eye);
    float distance_b = length(point_b.xyz - ref_eye);
    return abs(distance_a - distance_b) <= continuity * min(distance_a, distance_b);
}

void splat(int index, bool reflection) {
    if (!participates(index, reflection)) return;
    vec4 point = splat_point(index, reflection);
    Splat centre = project_point(point);
    if (!centre.valid) return;
    ivec2 texel = ivec2(index % ref_size.x, index / ref_size.x);
    vec2 half_extent = vec2(0.5);
    const ivec2 offsets[4] = ivec2[4](ivec2(1, 0), ivec2(-1, 0), ivec2(0, 1), ivec2(0, -1));
    for (int k = 0; k < 4; ++k) {
        ivec2 other = texel + offsets[k];
        if (any(lessThan(other, ivec2(0))) || any(greaterThanEqual(other, ref_size))) continue;
        int other_index = other.y * ref_size.x + other.x;
        if (!participates(other_index, reflection)) continue;
        vec4 other_point = splat_point(other_index, reflection);
        if (!connected(index, other_index, point, other_point)) continue;
        Splat neighbour = project_point(other_point);
        if (!neighbour.valid) continue;
        half_extent = max(half_extent, 0.5 * abs(neighbour.pixel - centre.pixel));
    }
    half_extent = min(half_extent, vec2(MAX_FOOTPRINT));
    ivec2 low = ivec2(ceil(centre.pixel - half_extent - 0.5));
    ivec2 high = ivec2(floor(centre.pixel + half_extent - 0.5));
    high = max(high, low);  // always at least the pixel nearest the projection
    low = max(low, ivec2(0));
    high = min(high, out_size - 1);
    for (int y = low.y; y <= high.y; ++y) {
        for (int x = low.x; x <= high.x; ++x) {
            int target = y * out_size.x + x;
#if defined DEPTH_PASS
            if (reflection) atomicMin(reflection_depth[target], centre.key);
            else atomicMin(diffuse_depth[target], centre.key);
#else
            if (reflection) {
                if (reflection_depth[target] == centre.key) atomicMin(reflection_index[target], uint(index));
            } else {
                if (diffuse_depth[target] == centre.key) atomicMin(diffuse_index[target], uint(index));
            }
#endif
        }
    }
}

void main() {
    ivec2 texel = ivec2(gl_GlobalInvocationID.xy);
    if (any(greaterThanEqual(texel, ref_size))) return;
    int index = texel.y * ref_size.x + texel.x;
    splat(index, false);
#if defined WITH_REFLECTION
    splat(index, true);
#endif
}
