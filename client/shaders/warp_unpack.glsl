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
// With glass, the transmissive texels whose paths warp_unpack_glass.glsl decodes, listed (a
// count, then texel indices): a pass of its own over them, since on llvmpipe the decode
// inlined here slowed every texel of this pass, glass or not. Held paths are not listed: the
// refraction search never matches them, and their decoded texels keep the clear value.
layout(std430, binding = GLASS_TEXELS_BINDING) buffer GlassTexels { uint glass_texels[]; };
#endif

void main() {
    ivec2 texel = ivec2(gl_GlobalInvocationID.xy);
    if (any(greaterThanEqual(texel, ref_size))) return;
    uvec4 g = geometry_at(texel);
#if defined HAS_GLASS
    if (transmissive(g) && !held(g)) {
        uint slot = atomicAdd(glass_texels[0], 1u);
        glass_texels[1u + slot] = uint(texel.y * ref_size.x + texel.x);
    }
#endif
    if (!reflects(g)) return;  // the texture was cleared to (0, 0, 0, -1)
    imageStore(hits, texel, reflected_point(g, texel, texel_position(g, texel).xyz));
}
