#version 430
// Layered G-buffer raytracer. Compiled twice: with PRIMARY_PASS (camera rays: diffuse
// layer, positions, normals) and with REFLECTION_PASS (one mirror bounce per reflective
// pixel, traced with the normal image the server chose: raw or smoothed).
// Defines supplied by server/raytracer.py: NUM_SPHERES, NUM_QUADS, NUM_TRIANGLES,
// NUM_OBJECTS, LOCAL_X, LOCAL_Y.

layout(local_size_x = LOCAL_X, local_size_y = LOCAL_Y) in;

struct BvhNode {
    vec3 bmin;
    int a;  // inner: left child (right is a + 1); leaf: first triangle
    vec3 bmax;
    int b;  // inner: 0; leaf: triangle count
};

layout(std430, binding = 0) readonly buffer Nodes { BvhNode nodes[]; };
// Three vec4 per triangle: corner positions; w of the first holds the object id.
layout(std430, binding = 1) readonly buffer TrianglePositions { vec4 triangle_positions[]; };
// Three vec4 per triangle: vertex normals.
layout(std430, binding = 2) readonly buffer TriangleNormals { vec4 triangle_normals[]; };
// Two vec4 per sphere: (centre, radius), (object id, 0, 0, 0).
layout(std430, binding = 3) readonly buffer Spheres { vec4 spheres[]; };
// Four vec4 per quad: (corner, object id), edge_u, edge_v, w = n / dot(n, n).
layout(std430, binding = 4) readonly buffer Quads { vec4 quads[]; };
// One vec4 per object: albedo, reflectivity.
layout(std430, binding = 5) readonly buffer Materials { vec4 materials[]; };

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
    float x = u * float(size.x) - 0.5;
    float y = v * float(size.y) - 0.5;
    float x0f = floor(x);
    float y0f = floor(y);
    float fx = x - x0f;
    float fy = y - y0f;
    int x0 = int(x0f) % size.x;
    if (x0 < 0) x0 += size.x;
    int x1 = (x0 + 1) % size.x;
    int y0 = clamp(int(y0f), 0, size.y - 1);
    int y1 = clamp(int(y0f) + 1, 0, size.y - 1);
    vec3 top = mix(texelFetch(environment, ivec2(x0, y0), 0).rgb,
                   texelFetch(environment, ivec2(x1, y0), 0).rgb, fx);
    vec3 bottom = mix(texelFetch(environment, ivec2(x0, y1), 0).rgb,
                      texelFetch(environment, ivec2(x1, y1), 0).rgb, fx);
    return mix(top, bottom, fy);
}

void intersect_spheres(vec3 origin, vec3 dir, inout Hit hit) {
    for (int i = 0; i < NUM_SPHERES; ++i) {
        vec4 sphere = spheres[2 * i];
        vec3 oc = origin - sphere.xyz;
        float b = dot(oc, dir);
        // Discriminant from the ray's closest approach: no cancellation of two large squares.
        vec3 closest = oc - b * dir;
        float disc = sphere.w * sphere.w - dot(closest, closest);
        if (disc < 0.0) continue;
        float root = sqrt(disc);
        float t = -b - root;
        if (t <= 0.0) t = -b + root;
        if (t > 0.0 && t < hit.t) {
            hit.t = t;
            hit.object_id = int(spheres[2 * i + 1].x);
            hit.normal = (origin + t * dir - sphere.xyz) / sphere.w;
        }
    }
}

void intersect_quads(vec3 origin, vec3 dir, inout Hit hit) {
    for (int i = 0; i < NUM_QUADS; ++i) {
        vec4 corner = quads[4 * i];
        vec3 edge_u = quads[4 * i + 1].xyz;
        vec3 edge_v = quads[4 * i + 2].xyz;
        vec3 w = quads[4 * i + 3].xyz;
        vec3 n = cross(edge_u, edge_v);
        float denom = dot(n, dir);
        if (abs(denom) < 1e-12) continue;
        float t = dot(n, corner.xyz - origin) / denom;
        if (t <= 0.0 || t >= hit.t) continue;
        vec3 rel = origin + t * dir - corner.xyz;
        float s = dot(w, cross(rel, edge_v));
        float r = dot(w, cross(edge_u, rel));
        if (s < 0.0 || s > 1.0 || r < 0.0 || r > 1.0) continue;
        hit.t = t;
        hit.object_id = int(corner.w);
        hit.normal = normalize(n);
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
    int stack_node[40];
    float stack_t[40];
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
    return albedo * (ambient + max(0.0, dot(normal, light_to))) * light_color;
}

#if defined PRIMARY_PASS
uniform vec3 pixel_right;    // camera right * tan(fov_x / 2)
uniform vec3 pixel_up;       // camera up * tan(fov_y / 2)
uniform vec3 forward;        // unit viewing direction

layout(rgba32f, binding = 0) writeonly uniform image2D color_out;     // diffuse rgb, reflectivity
layout(rgba32f, binding = 1) writeonly uniform image2D position_out;  // position (or direction), t (-1)
layout(rgba32f, binding = 2) writeonly uniform image2D normal_out;    // normal, object id (-1)

void main() {
    ivec2 pixel = ivec2(gl_GlobalInvocationID.xy);
    if (pixel.x >= image_size.x || pixel.y >= image_size.y) return;
    vec2 ndc = vec2((float(pixel.x) + 0.5) / float(image_size.x) * 2.0 - 1.0,
                    1.0 - (float(pixel.y) + 0.5) / float(image_size.y) * 2.0);
    vec3 dir = normalize(forward + ndc.x * pixel_right + ndc.y * pixel_up);
    Hit hit = trace(eye, dir);
    if (hit.object_id < 0) {
        imageStore(color_out, pixel, vec4(sample_environment(dir), 0.0));
        imageStore(position_out, pixel, vec4(dir, -1.0));
        imageStore(normal_out, pixel, vec4(0.0, 0.0, 0.0, -1.0));
        return;
    }
    float reflectivity = materials[hit.object_id].a;
    imageStore(color_out, pixel, vec4(shade_diffuse(hit.object_id, hit.normal), reflectivity));
    imageStore(position_out, pixel, vec4(eye + hit.t * dir, hit.t));
    imageStore(normal_out, pixel, vec4(hit.normal, float(hit.object_id)));
}
#endif

#if defined REFLECTION_PASS
layout(rgba32f, binding = 0) readonly uniform image2D color_in;
layout(rgba32f, binding = 1) readonly uniform image2D position_in;
layout(rgba32f, binding = 2) readonly uniform image2D normal_in;             // raw normals
layout(rgba32f, binding = 3) readonly uniform image2D reflection_normal_in;  // may be normal_in's texture
layout(rgba32f, binding = 4) writeonly uniform image2D reflected_color_out;     // rgb, escaped flag
layout(rgba32f, binding = 5) writeonly uniform image2D reflected_position_out;  // position or direction, t
layout(rgba32f, binding = 6) writeonly uniform image2D final_out;

void main() {
    ivec2 pixel = ivec2(gl_GlobalInvocationID.xy);
    if (pixel.x >= image_size.x || pixel.y >= image_size.y) return;
    vec4 color = imageLoad(color_in, pixel);
    float reflectivity = color.a;
    if (reflectivity <= 0.0) {
        imageStore(reflected_color_out, pixel, vec4(0.0));
        imageStore(reflected_position_out, pixel, vec4(0.0));
        imageStore(final_out, pixel, vec4(color.rgb, 1.0));
        return;
    }
    vec4 position = imageLoad(position_in, pixel);
    vec3 surface = position.xyz;
    vec3 incoming = normalize(surface - eye);
    vec3 normal = normalize(imageLoad(reflection_normal_in, pixel).xyz);
    vec3 raw_normal = imageLoad(normal_in, pixel).xyz;
    vec3 dir = reflect(incoming, normal);
    vec3 origin = surface + raw_normal * SURFACE_OFFSET * max(1.0, length(surface));
    Hit hit = trace(origin, dir);
    vec4 reflected;
    vec4 reflected_position;
    if (hit.object_id < 0) {
        reflected = vec4(sample_environment(dir), 1.0);
        reflected_position = vec4(dir, -1.0);
    } else {
        reflected = vec4(shade_diffuse(hit.object_id, hit.normal), 0.0);
        reflected_position = vec4(origin + hit.t * dir, hit.t);
    }
    imageStore(reflected_color_out, pixel, reflected);
    imageStore(reflected_position_out, pixel, reflected_position);
    imageStore(final_out, pixel, vec4(mix(color.rgb, reflected.rgb, reflectivity), 1.0));
}
#endif
