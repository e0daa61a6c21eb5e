#version 430
// Once per received frame: the reflected point of every reference texel, decoded from its
// words into a float texture (ref_hits: xyz, w = 1 hit, 0 escaped direction, -1 the texel
// does not reflect). The search looks four of them up per step; a float texel costs one
// fetch there instead of a fetch and the whole decode.
// Defines: LOCAL_X, LOCAL_Y; HAS_GLASS for scenes with glass.

layout(local_size_x = LOCAL_X, local_size_y = LOCAL_Y) in;

#include "reference.glsl"

layout(rgba32f, binding = HITS_IMAGE_UNIT) writeonly uniform image2D hits;
#if defined HAS_GLASS
// With glass, the stored paths of transmissive texels too (ref_exits, ref_ends; the others
// keep the clear value, w = -1, as do held paths, which the refraction search never matches;
// an unfolded path's end has 2 added to its w), a solid's outward normal at the exit
// (ref_exit_normals, w = 1) and what the reference sees at the end: decoded here once
// instead of per look-up.
layout(rgba32f, binding = EXITS_IMAGE_UNIT) writeonly uniform image2D exits;
layout(rgba32f, binding = ENDS_IMAGE_UNIT) writeonly uniform image2D ends;
layout(rgba32f, binding = EXIT_NORMALS_IMAGE_UNIT) writeonly uniform image2D exit_normals;
// The diffuse colour the reference sees at a texel's end (ref_seen_ends, w = 1), where it
// sees that end directly (reference.glsl, seen_in_reference).
layout(rgba32f, binding = SEEN_ENDS_IMAGE_UNIT) writeonly uniform image2D seen_ends;
#endif

void main() {
    ivec2 texel = ivec2(gl_GlobalInvocationID.xy);
    if (any(greaterThanEqual(texel, ref_size))) return;
    uvec4 g = geometry_at(texel);
#if defined HAS_GLASS
    if (transmissive(g) && !held(g)) {
        vec4 exit_point, end;
        glass_path(texel, g, exit_point, end);
        imageStore(exits, texel, exit_point);
        imageStore(ends, texel, unfolded(g) ? end + vec4(0.0, 0.0, 0.0, 2.0) : end);
        vec3 seen;  // (an unfolded end is a point of the scene's mirror image: never)
        if (end.w == 1.0 && !unfolded(g) && seen_in_reference(end.xyz, seen)) {
            imageStore(seen_ends, texel, vec4(seen, 1.0));
        }
        vec4 material = glass_material(g);
        if (material.z < 0.5) {
            vec3 inside = refract(ref_ray(texel), shading_normal(texel, g), 1.0 / material.y);
            vec3 leaving = word_normal(glass_at(texel).z);  // the stored leaving direction
            imageStore(exit_normals, texel, vec4(exit_normal(inside, leaving, material.y), 1.0));
        }
    }
#endif
    if (!reflects(g)) return;  // the texture was cleared to (0, 0, 0, -1)
    imageStore(hits, texel, reflected_point(g, texel, texel_position(g, texel).xyz));
}
