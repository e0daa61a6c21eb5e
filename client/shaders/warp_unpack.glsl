#version 430
// Once per received frame: the reflected point of every reference texel, decoded from its
// words into a float texture (ref_hits: xyz, w = 1 hit, 0 escaped direction, -1 the texel
// does not reflect). The search looks four of them up per step; a float texel costs one
// fetch there instead of a fetch and the whole decode.
// Defines: LOCAL_X, LOCAL_Y.

layout(local_size_x = LOCAL_X, local_size_y = LOCAL_Y) in;

#include "reference.glsl"

layout(rgba32f, binding = HITS_IMAGE_UNIT) writeonly uniform image2D hits;

void main() {
    ivec2 texel = ivec2(gl_GlobalInvocationID.xy);
    if (any(greaterThanEqual(texel, ref_size))) return;
    uvec4 g = geometry_at(texel);
    if (!reflects(g)) return;  // the texture was cleared to (0, 0, 0, -1)
    imageStore(hits, texel, reflected_point(g, texel, texel_position(g, texel).xyz));
}
