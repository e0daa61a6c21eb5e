#version 430
// Layered G-buffer raytracer. PRIMARY_PASS traces camera rays (diffuse layer, positions,
// normals); REFLECTION_PASS traces one mirror bounce per reflective pixel. With both
// defined the two run fused in one dispatch (no smoothing in between); with only
// REFLECTION_PASS the bounce reads the primary results and the (smoothed) normals back.
// GLASS_PASS (scenes with glass, HAS_GLASS) adds the glass share afterwards (glass.glsl).
// Defines supplied by server/raytracer.py: NUM_SPHERES, NUM_QUADS, NUM_TRIANGLES,
// SPHERE_DATA, QUAD_DATA, MATERIAL_DATA (vec4 lists), STACK_SIZE (the BVH depth bound),
// LOCAL_X, LOCAL_Y; with glass, GLASS_DATA.

layout(local_size_x = LOCAL_X, local_size_y = LOCAL_Y) in;

struct BvhNode {
    vec3 bmin;
    int a;  // inner: left child (right is a + 1); leaf: first triangle
    vec3 bmax;
    int b;  // inner: 0; leaf: triangle count
};

layout(std430, binding = NODES_BINDING) readonly buffer Nodes { BvhNode nodes[]; };
// Three vec4 per triangle: corner positions; w of the first holds the object id.
layout(std430, binding = TRIANGLE_POSITIONS_BINDING) readonly buffer TrianglePositions { vec4 triangle_positions[]; };
// Three vec4 per triangle: vertex normals.
layout(std430, binding = TRIANGLE_NORMALS_BINDING) readonly buffer TriangleNormals { vec4 triangle_normals[]; };

// Analytic objects and materials are compiled in as constants: on llvmpipe that is about
// twice as fast as reading them from storage buffers. A trailing dummy keeps arrays non-empty.
// Two vec4 per sphere: (centre, radius), (object id, 0, 0, 0).
const vec4 spheres[2 * NUM_SPHERES + 1] = vec4[](SPHERE_DATA vec4(0.0));
// Four vec4 per quad: (unit normal, dot(normal, corner)), (corner, object id), dual_u, dual_v:
// the in-plane coordinates of a point p are s = dot(dual_u, p - corner), r = dot(dual_v, p - corner).
const vec4 quads[4 * NUM_QUADS + 1] = vec4[](QUAD_DATA vec4(0.0));
// One vec4 per object: albedo, reflectivity.
const vec4 materials[] = vec4[](MATERIAL_DATA vec4(0.0));

uniform sampler2D environment;  // equirectangular, RGBA32F, row 0 = top (v = 0)
uniform vec3 light_to;          // -normalize(light.direction)
uniform vec3 light_color;
uniform float ambient;
uniform ivec2 image_size;
uniform vec3 eye;

const float PI = 3.14159265358979;
const float INF = 1e30;
const float SURFACE_OFFSET = 2e-5;  // relative to the distance from the world origin

struct Hit {
    float t;
    int object_id;  // -1: no hit
    vec3 normal;    // unit shading normal, not yet turned toward the ray
};

vec3 sample_environment(vec3 d) {
    // Bilinear between texel centres, wrapping in u and clamping in v.
    ivec2 size = textureSize(environment, 0);
    float u = atan(d.x, d.z) / (2.0 * PI) + 0.5;
    float v = acos(clamp(d.y, -1.0, 1.0)) / PI;
    precise float x = u * float(size.x) - 0.5;
    precise float y = v * float(size.y) - 0.5;
    float x0f = floor(x);
    float y0f = floor(y);
    float fx = x - x0f;
    float fy = y - y0f;
    int x0 = int(x0f) % size.x;
    if (x0 < 0) x0 += size.x;
    int x1 = (x0 + 1) % size.x;
    int y0 = clamp(int(y0f), 0, size.y - 1);
    int y1 = clamp(int(y0f) + 1, 0, size.y - 1);
    // precise: every program variant computes the same colour bits (no fused multiply-adds),
    // so packed words match the float layers of another variant exactly.
    precise vec3 top = mix(texelFetch(environment, ivec2(x0, y0), 0).rgb,
                   texelFetch(environment, ivec2(x1, y0), 0).rgb, fx);
    precise vec3 bottom = mix(texelFetch(environment, ivec2(x0, y1), 0).rgb,
                      texelFetch(environment, ivec2(x1, y1), 0).rgb, fx);
    precise vec3 color = mix(top, bottom, fy);
    return color;
}

// Branch-free loops: on llvmpipe (SIMD over invocations) selects beat divergent branches.
void intersect_spheres(vec3 origin, vec3 dir, inout Hit hit) {
    for (int i = 0; i < NUM_SPHERES; ++i) {
        vec4 sphere = spheres[2 * i];
        vec3 oc = origin - sphere.xyz;
        float b = dot(oc, dir);
        // Discriminant from the ray's closest approach: no cancellation of two large squares.
        vec3 closest = oc - b * dir;
        float disc = sphere.w * sphere.w - dot(closest, closest);
        float root = sqrt(max(disc, 0.0));
        float t = -b - root;
        t = t > 0.0 ? t : -b + root;
        bool better = disc >= 0.0 && t > 0.0 && t < hit.t;
        hit.t = better ? t : hit.t;
        hit.object_id = better ? int(spheres[2 * i + 1].x) : hit.object_id;
        hit.normal = better ? (origin + t * dir - sphere.xyz) / sphere.w : hit.normal;
    }
}

void intersect_quads(vec3 origin, vec3 dir, inout Hit hit) {
    for (int i = 0; i < NUM_QUADS; ++i) {
        vec4 plane = quads[4 * i];            // unit normal n, offset dot(n, corner)
        vec4 corner = quads[4 * i + 1];       // corner, object id
        vec3 dual_u = quads[4 * i + 2].xyz;   // s = dot(dual_u, p - corner)
        vec3 dual_v = quads[4 * i + 3].xyz;   // r = dot(dual_v, p - corner)
        float t = (plane.w - dot(plane.xyz, origin)) / dot(plane.xyz, dir);
        vec3 rel = origin + t * dir - corner.xyz;
        float s = dot(dual_u, rel);
        float r = dot(dual_v, rel);
        bool better = t > 0.0 && t < hit.t && min(s, r) >= 0.0 && max(s, r) <= 1.0;
        hit.t = better ? t : hit.t;
        hit.object_id = better ? int(corner.w) : hit.object_id;
        hit.normal = better ? plane.xyz : hit.normal;
    }
}

#if NUM_TRIANGLES > 0
bool box_entry(vec3 bmin, vec3 bmax, vec3 origin, vec3 inv_dir, float t_best, out float t_enter) {
    vec3 t0 = (bmin - origin) * inv_dir;
    vec3 t1 = (bmax - origin) * inv_dir;
    vec3 near = min(t0, t1);
    vec3 far = max(t0, t1);
    t_enter = max(max(near.x, near.y), max(near.z, 0.0));
    float t_exit = min(min(far.x, far.y), min(far.z, t_best));
    return t_enter <= t_exit;
}

void intersect_leaf(int first, int count, vec3 origin, vec3 dir, inout Hit hit) {
    for (int k = first; k < first + count; ++k) {
        vec3 p0 = triangle_positions[3 * k].xyz;
        vec3 e1 = triangle_positions[3 * k + 1].xyz - p0;
        vec3 e2 = triangle_positions[3 * k + 2].xyz - p0;
        vec3 pv = cross(dir, e2);
        float det = dot(e1, pv);
        if (abs(det) < 1e-14) continue;
        float inv_det = 1.0 / det;
        vec3 tv = origin - p0;
        float u = dot(tv, pv) * inv_det;
        if (u < 0.0 || u > 1.0) continue;
        vec3 qv = cross(tv, e1);
        float v = dot(dir, qv) * inv_det;
        if (v < 0.0 || u + v > 1.0) continue;
        float t = dot(e2, qv) * inv_det;
        if (t <= 0.0 || t >= hit.t) continue;
        hit.t = t;
        hit.object_id = int(triangle_positions[3 * k].w);
        hit.normal = normalize((1.0 - u - v) * triangle_normals[3 * k].xyz
                               + u * triangle_normals[3 * k + 1].xyz
                               + v * triangle_normals[3 * k + 2].xyz);
    }
}

void intersect_bvh(vec3 origin, vec3 dir, inout Hit hit) {
    vec3 inv_dir = 1.0 / dir;  // IEEE infinities for zero components are what the slabs need
    float t_enter;
    if (!box_entry(nodes[0].bmin, nodes[0].bmax, origin, inv_dir, hit.t, t_enter)) return;
    int stack_node[STACK_SIZE];
    float stack_t[STACK_SIZE];
    int depth = 0;
    int node = 0;
    while (true) {
        BvhNode current = nodes[node];
        if (current.b > 0) {
            intersect_leaf(current.a, current.b, origin, dir, hit);
        } else {
            float t_left, t_right;
            bool hit_left = box_entry(nodes[current.a].bmin, nodes[current.a].bmax, origin, inv_dir, hit.t, t_left);
            bool hit_right = box_entry(nodes[current.a + 1].bmin, nodes[current.a + 1].bmax, origin, inv_dir, hit.t, t_right);
            if (hit_left && hit_right) {
                bool left_first = t_left <= t_right;
                stack_node[depth] = left_first ? current.a + 1 : current.a;
                stack_t[depth] = left_first ? t_right : t_left;
                ++depth;
                node = left_first ? current.a : current.a + 1;
                continue;
            }
            if (hit_left || hit_right) {
                node = hit_left ? current.a : current.a + 1;
                continue;
            }
        }
        // Pop the nearest pending node that can still hold a closer hit.
        bool found = false;
        while (depth > 0) {
            --depth;
            if (stack_t[depth] < hit.t) {
                node = stack_node[depth];
                found = true;
                break;
            }
        }
        if (!found) return;
    }
}
#endif

Hit trace(vec3 origin, vec3 dir) {
    Hit hit = Hit(INF, -1, vec3(0.0));
    intersect_spheres(origin, dir, hit);
    intersect_quads(origin, dir, hit);
#if NUM_TRIANGLES > 0
    intersect_bvh(origin, dir, hit);
#endif
    if (hit.object_id >= 0 && dot(hit.normal, dir) > 0.0) hit.normal = -hit.normal;
    return hit;
}

vec3 shade_diffuse(int object_id, vec3 normal) {
    vec3 albedo = materials[object_id].rgb;
    precise vec3 color = albedo * (ambient + max(0.0, dot(normal, light_to))) * light_color;
    return color;
}

#if defined HAS_GLASS
// Glass (docs/scenes.md "Glass"): only scenes that have it compile this. The glass pass
// (glass.glsl, GLASS_PASS) adds the glass share to the float composite (rwarp render's final
// image, the harness's ground truth) or writes the glass planes of the packed frame.
// One vec4 per object: transmission, ior, 1 for a thin sheet (a quad) else 0, unused.
const vec4 glass[] = vec4[](GLASS_DATA vec4(0.0));
// The glass pixels of the frame, for the glass pass: their count, then their indices. The
// main pass writes the opaque composite and lists the pixel; the glass pass, a dispatch over
// the list alone, adds the glass share (llvmpipe runs a workgroup's lanes together: spread
// among other pixels, a few glass ones held up their whole group).
layout(std430, binding = GLASS_PIXELS_BINDING) buffer GlassPixels { uint glass_pixels[]; };
#endif

uniform vec3 pixel_right;    // camera right * tan(fov_x / 2)
uniform vec3 pixel_up;       // camera up * tan(fov_y / 2)
uniform vec3 forward;        // unit viewing direction

// The camera ray through the centre of `pixel` (both passes compute it the same way, so a
// split frame matches a fused one bit for bit).
vec3 primary_direction(ivec2 pixel) {
    vec2 ndc = vec2((float(pixel.x) + 0.5) / float(image_size.x) * 2.0 - 1.0,
                    1.0 - (float(pixel.y) + 0.5) / float(image_size.y) * 2.0);
    return normalize(forward + ndc.x * pixel_right + ndc.y * pixel_up);
}

// Per-pixel storage buffers at index row * width + column (row 0 = top). Storage buffers,
// not images (image stores are several times slower on llvmpipe).
#if defined PACKED_OUTPUT
// PACKED_OUTPUT: the words of common/packed_frame.py, plane p of pixel i at p * pixels + i,
// in the order of PLANE_NAMES. The split (smoothing) path keeps the floats the smoother and
// the reflection pass read in their scratch buffers (bindings from server/raytracer.py).
#include "packing.glsl"
layout(std430, binding = PLANES_BINDING) buffer Planes { uint planes[]; };
const int ID_FLAGS = 0;
const int DEPTH = 1;
const int NORMAL = 2;
const int DIFFUSE_COLOR = 3;
const int REFLECTION_NORMAL = 4;
const int REFLECTED_COLOR = 5;
const int REFLECTED_DISTANCE = 6;
const int REFRACTED_COLOR = 7;  // the glass planes: scenes with glass only
const int EXIT_DISTANCE = 8;
const int EXIT_DIRECTION = 9;
const int REFRACTED_DISTANCE = 10;
void put(int plane, int index, uint word) {
    planes[plane * image_size.x * image_size.y + index] = word;
}
#else
// Float layers (rwarp render, ground truth): whole vec4s (three scalar stores cost three
// scatters).
layout(std430, binding = COLOR_K_BINDING) buffer ColorK { vec4 color_k[]; };                // diffuse rgb, reflectivity
layout(std430, binding = REFLECTED_COLOR_BINDING) buffer ReflectedColor { vec4 reflected_color[]; };   // rgb, 1 if escaped
layout(std430, binding = REFLECTED_POSITION_BINDING) buffer ReflectedPosition { vec4 reflected_position[]; };  // position or direction
layout(std430, binding = FINAL_BINDING) buffer FinalColor { vec4 final_color[]; };
#endif
layout(std430, binding = POSITION_T_BINDING) buffer PositionT { vec4 position_t[]; };          // position or direction, t or -1
layout(std430, binding = NORMAL_ID_BINDING) buffer NormalId { vec4 normal_id[]; };            // normal, object id or -1
layout(std430, binding = REFLECTION_NORMAL_BINDING) buffer ReflectionNormal { vec4 reflection_normal[]; };

#if defined PRIMARY_PASS
void write_background(int index, vec3 dir, vec3 sky) {
  #if defined PACKED_OUTPUT
    put(ID_FLAGS, index, 0u);
    put(DEPTH, index, 0u);
    put(NORMAL, index, 0u);
    put(DIFFUSE_COLOR, index, pack_color(sky));
    put(REFLECTED_COLOR, index, 0u);
    put(REFLECTED_DISTANCE, index, 0u);
    #if !defined REFLECTION_PASS
    put(REFLECTION_NORMAL, index, 0u);
    position_t[index] = vec4(dir, -1.0);
    normal_id[index] = vec4(0.0, 0.0, 0.0, -1.0);
    #endif
  #else
    color_k[index] = vec4(sky, 0.0);
    position_t[index] = vec4(dir, -1.0);
    normal_id[index] = vec4(0.0, 0.0, 0.0, -1.0);
    reflected_color[index] = vec4(0.0);
    reflected_position[index] = vec4(0.0);
    final_color[index] = vec4(sky, 1.0);
  #endif
}

void write_surface(int index, vec3 surface, float t, Hit hit, vec4 diffuse) {
  #if defined PACKED_OUTPUT
    put(DEPTH, index, pack_distance(eye, surface, depth_step, depth_mantissa));
    put(NORMAL, index, pack_octahedral(hit.normal));
    put(DIFFUSE_COLOR, index, pack_color(diffuse.rgb));
    #if !defined REFLECTION_PASS
    position_t[index] = vec4(surface, t);
    normal_id[index] = vec4(hit.normal, float(hit.object_id));
    #endif
  #else
    color_k[index] = diffuse;
    position_t[index] = vec4(surface, t);
    normal_id[index] = vec4(hit.normal, float(hit.object_id));
  #endif
}
#endif

#if defined REFLECTION_PASS
// One bounce from `surface`, seen along `incoming`: writes the reflection layers (and the
// composite, or the pixel's ids and flags). `stored_normal` is the reflection normal as the
// smoother wrote it (the reflection is traced along its normalised direction `mirror_normal`).
void trace_reflection(int index, int object_id, vec3 surface, vec3 incoming, vec3 raw_normal,
                      vec3 stored_normal, vec3 mirror_normal, vec4 diffuse) {
  #if defined PACKED_OUTPUT && !defined PRIMARY_PASS
    put(REFLECTION_NORMAL, index,
        octahedral_delta(pack_octahedral(stored_normal), pack_octahedral(raw_normal)));
  #endif
  #if defined HAS_GLASS
    float transmission = glass[object_id].x;
    if (diffuse.a <= 0.0 && transmission <= 0.0) {
  #else
    if (diffuse.a <= 0.0) {
  #endif
  #if defined PACKED_OUTPUT
        put(ID_FLAGS, index, pack_ids(object_id, false, false));
        put(REFLECTED_COLOR, index, 0u);
        put(REFLECTED_DISTANCE, index, 0u);
  #else
        reflected_color[index] = vec4(0.0);
        reflected_position[index] = vec4(0.0);
        final_color[index] = vec4(diffuse.rgb, 1.0);
  #endif
        return;
    }
    vec3 dir = reflect(incoming, mirror_normal);
    vec3 origin = surface + raw_normal * SURFACE_OFFSET * max(1.0, length(surface));
    Hit hit = trace(origin, dir);
    bool escaped = hit.object_id < 0;
    vec3 reflected = escaped ? sample_environment(dir) : shade_diffuse(hit.object_id, hit.normal);
    // Along the ray from the surface point itself (not from the nudged origin), so that the
    // direction from the surface to the hit is exactly the reflected direction.
    precise vec3 hit_point = surface + hit.t * dir;
  #if defined PACKED_OUTPUT
    put(ID_FLAGS, index, pack_ids(object_id, true, escaped));
    put(REFLECTED_COLOR, index, pack_color(reflected));
    put(REFLECTED_DISTANCE, index, escaped ? 0u : pack_distance(surface, hit_point, distance_step, distance_mantissa));
  #else
    reflected_color[index] = vec4(reflected, escaped ? 1.0 : 0.0);
    reflected_position[index] = vec4(escaped ? dir : hit_point, escaped ? -1.0 : hit.t);
    final_color[index] = vec4(mix(diffuse.rgb, reflected, diffuse.a), 1.0);
  #endif
  #if defined HAS_GLASS
    if (transmission > 0.0) {  // for the glass pass
        glass_pixels[1u + atomicAdd(glass_pixels[0], 1u)] = uint(index);
    }
  #endif
}
#endif

#if defined GLASS_PASS
#include "glass.glsl"
#else
void main() {
    ivec2 pixel = ivec2(gl_GlobalInvocationID.xy);
    if (pixel.x >= image_size.x || pixel.y >= image_size.y) return;
    int index = pixel.y * image_size.x + pixel.x;
#if defined PRIMARY_PASS
    vec3 dir = primary_direction(pixel);
    Hit hit = trace(eye, dir);
    if (hit.object_id < 0) {
        write_background(index, dir, sample_environment(dir));
        return;
    }
    precise vec3 surface = eye + hit.t * dir;
    vec4 diffuse = vec4(shade_diffuse(hit.object_id, hit.normal), materials[hit.object_id].a);
    write_surface(index, surface, hit.t, hit, diffuse);
  #if defined REFLECTION_PASS
    trace_reflection(index, hit.object_id, surface, dir, hit.normal, hit.normal, hit.normal,
                     diffuse);
  #endif
#else
    vec4 position = position_t[index];
    if (position.w < 0.0) return;  // background: the primary pass wrote everything
    vec4 normal = normal_id[index];
    int object_id = int(normal.w);
    vec3 stored = reflection_normal[index].xyz;
  #if defined PACKED_OUTPUT
    vec4 diffuse = vec4(0.0, 0.0, 0.0, materials[object_id].a);  // the colour is written
  #else
    vec4 diffuse = color_k[index];
  #endif
    trace_reflection(index, object_id, position.xyz, primary_direction(pixel), normal.xyz,
                     stored, normalize(stored), diffuse);
#endif
}
#endif
