// The glass pass of raytrace.glsl (GLASS_PASS; included there, after the tracing functions
// and the float layers' buffers): over the glass pixels the main pass listed, the light
// refracted through each and its Fresnel split with the reflection (docs/scenes.md "Glass").

// Internal segments a path through a solid may take (each ends where it meets the surface
// from inside); what is still inside after the last one is dropped: it adds black.
const int MAX_GLASS_SEGMENTS = 4;
// Total reflections inside before the exit that a stored path is unfolded across; a path
// that reflects totally more often before light leaves is held. Measured on the glass block
// of the built-in scene (grazing strafe, orbit): unfolding more lost to holding them
// (BENCHMARKS.md "Refraction in the warp").
const int MAX_UNFOLDED = 1;

#include "../../common/shaders/fresnel.glsl"

// A point just off `surface` on the side `side` points to (the offset of the mirror rays).
vec3 nudged(vec3 surface, vec3 side) {
    return surface + side * SURFACE_OFFSET * max(1.0, length(surface));
}

// What a ray leaving the glass sees: the diffuse colour where it hits, the environment where
// it escapes (another glass or mirror surface shows its diffuse colour: no further bounce).
// `end`: where it hits (w = 1) or its direction (w = 0).
vec3 seen_along(vec3 origin, vec3 dir, out vec4 end) {
    Hit hit = trace(origin, dir);
    if (hit.object_id < 0) {
        end = vec4(dir, 0.0);
        return sample_environment(dir);
    }
    end = vec4(origin + hit.t * dir, 1.0);
    return shade_diffuse(hit.object_id, hit.normal);
}

// What the refraction layer keeps of a path (docs/layers.md "Refraction"): the first place
// light leaves the glass, the direction it leaves in and where that ray ends, unfolded across
// the total reflections before it (each mirrors the rest of the path about its face, so that
// the exit lies along the first inside segment; `unfolded`); `held` where nothing leaves
// within the segments, or only after more than MAX_UNFOLDED total reflections (the warp does
// not search those).
struct GlassPath {
    vec3 exit_point;
    vec3 exit_dir;
    vec4 end;
    bool held;
    bool unfolded;  // it reflected totally inside before it left
};

// The light that comes through the glass of `object_id`, hit at `surface` along `incoming`
// (`normal` faces the ray). A thin sheet lets the ray through unbent. A solid bends it in by
// Snell's law; where the path meets the surface from inside, the share 1 - F leaves (bent out,
// and seen along) and F is reflected inside, for up to MAX_GLASS_SEGMENTS segments.
vec3 refracted_light(int object_id, vec3 surface, vec3 incoming, vec3 normal, out GlassPath path) {
    vec4 material = glass[object_id];
    path.exit_point = surface;
    path.exit_dir = incoming;
    path.held = false;
    path.unfolded = false;
    if (material.z > 0.5) {
        return seen_along(nudged(surface, -normal), incoming, path.end);
    }
    float ior = material.y;
    vec3 dir = refract(incoming, normal, 1.0 / ior);
    vec3 origin = nudged(surface, -normal);
    vec3 light = vec3(0.0);
    float carried = 1.0;
    path.end = vec4(dir, 0.0);
    path.held = true;  // until light leaves
    vec3 first_dir = dir;
    vec3 previous = surface;
    float travelled = 0.0;  // along the path inside, up to `previous`
    vec3 mirrors[MAX_GLASS_SEGMENTS];  // the normals of the total reflections before the exit
    int mirrored = 0;
    for (int segment = 0; segment < MAX_GLASS_SEGMENTS; ++segment) {
        Hit inside = trace(origin, dir);
        if (inside.object_id < 0) {  // the path left without meeting the surface again
            return light + carried * sample_environment(dir);
        }
        vec3 point = origin + inside.t * dir;
        travelled += distance(previous, point);
        previous = point;
        float f = fresnel(-dot(dir, inside.normal), ior, 1.0);  // inside.normal faces the ray
        f = f < MIN_INSIDE_REFLECTION ? 0.0 : f;
        if (f < 1.0) {
            vec3 out_dir = refract(dir, inside.normal, ior);
            vec4 end;
            light += carried * (1.0 - f) * seen_along(nudged(point, -inside.normal), out_dir, end);
            if (path.held && mirrored <= MAX_UNFOLDED) {
                // Unfolded: the mirrors undone from the last to the first.
                vec3 leaving = out_dir;
                vec3 end_dir = end.xyz;
                for (int m = mirrored - 1; m >= 0; --m) {
                    leaving = reflect(leaving, mirrors[m]);
                    end_dir = reflect(end_dir, mirrors[m]);
                }
                path.exit_point = surface + travelled * first_dir;
                path.exit_dir = leaving;
                path.end = end.w == 0.0 ? vec4(end_dir, 0.0)
                                        : vec4(path.exit_point + distance(point, end.xyz) * leaving, 1.0);
                path.held = false;
                path.unfolded = mirrored > 0;
            }
        } else if (path.held && mirrored < MAX_GLASS_SEGMENTS) {
            mirrors[mirrored++] = inside.normal;  // (past MAX_UNFOLDED: counted, never used)
        }
        carried *= f;
        if (carried <= 0.0) break;
        dir = reflect(dir, inside.normal);
        origin = nudged(point, inside.normal);
    }
    return light;
}

// Over the listed glass pixels. Float layers: the glass share of the composite
// (docs/scenes.md "Glass"), Fresnel's split of the view at the surface between the
// reflection the main pass traced and the light refracted through. Packed words: the glass
// planes and flags (docs/layers.md "Refraction"); the client makes the composite.
void main() {
    uint group = gl_WorkGroupID.y * gl_NumWorkGroups.x + gl_WorkGroupID.x;  // rows of groups
    uint slot = group * uint(LOCAL_X * LOCAL_Y) + gl_LocalInvocationIndex;
    if (slot >= glass_pixels[0]) return;
    int index = int(glass_pixels[1u + slot]);
    vec3 incoming = primary_direction(ivec2(index % image_size.x, index / image_size.x));
    GlassPath path;
#if defined PACKED_OUTPUT
    Hit hit = trace(eye, incoming);  // as the main pass found it (the same ray, the same hit)
    precise vec3 surface = eye + hit.t * incoming;
    vec3 through = refracted_light(hit.object_id, surface, incoming, hit.normal, path);
    bool thin = glass[hit.object_id].z > 0.5;
    bool escaped = !path.held && path.end.w == 0.0;
    uint flags = TRANSMISSIVE_BIT | (escaped ? THROUGH_ESCAPED_BIT : 0u) | (path.held ? HELD_BIT : 0u)
                 | (path.unfolded ? UNFOLDED_BIT : 0u);
    put(ID_FLAGS, index, planes[ID_FLAGS * image_size.x * image_size.y + index] | flags);
    put(REFRACTED_COLOR, index, pack_color(through));
    put(EXIT_DISTANCE, index, thin || path.held ? 0u : pack_distance(surface, path.exit_point, distance_step, distance_mantissa));
    put(EXIT_DIRECTION, index, pack_octahedral(path.exit_dir));
    put(REFRACTED_DISTANCE, index, escaped || path.held ? 0u : pack_distance(path.exit_point, path.end.xyz, distance_step, distance_mantissa));
#else
    vec4 normal = normal_id[index];  // facing the camera ray, object id
    int object_id = int(normal.w);
    float f = fresnel(-dot(incoming, normal.xyz), 1.0, glass[object_id].y);
    vec3 through = refracted_light(object_id, position_t[index].xyz, incoming, normal.xyz, path);
    vec3 glassy = mix(through, reflected_color[index].rgb, f);
    final_color[index] = vec4(mix(final_color[index].rgb, glassy, glass[object_id].x), 1.0);
#endif
}
