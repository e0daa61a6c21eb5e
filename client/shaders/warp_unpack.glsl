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
// keep the clear value, w = -1, as do held paths, which the refraction search never matches).
layout(rgba32f, binding = EXITS_IMAGE_UNIT) writeonly uniform image2D exits;
layout(rgba32f, binding = ENDS_IMAGE_UNIT) writeonly uniform image2D ends;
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
        imageStore(ends, texel, end);
    }
#endif
    if (!reflects(g)) return;  // the texture was cleared to (0, 0, 0, -1)
    imageStore(hits, texel, reflected_point(g, texel, texel_position(g, texel).xyz));
}
