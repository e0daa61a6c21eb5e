#version 430
// Once per received frame of a scene with glass, over the texels warp_unpack.glsl listed
// (transmissive, not held): their stored paths decoded into float textures (ref_exits,
// ref_ends: an unfolded path's end has 2 added to its w), a solid's outward normal at the
// exit (ref_exit_normals, w = 1) and the diffuse colour the reference sees at the end, where
// it sees that end directly (ref_seen_ends, w = 1; reference.glsl, seen_in_reference). The
// refraction searches look these up instead of decoding the words per look-up; texels not
// listed keep the clear value, w = -1, which the searches never match. With FORGET_LISTED,
// run before warp_unpack.glsl on the list of the glass frame the textures held before: those
// texels back to the clear value (client/warp_textures.py clears the images only when made).
// Defines: GLASS_GROUP (invocations per workgroup), HAS_GLASS, FORGET_LISTED.

layout(local_size_x = GLASS_GROUP) in;

#include "reference.glsl"

layout(std430, binding = GLASS_TEXELS_BINDING) readonly buffer GlassTexels { uint glass_texels[]; };
layout(rgba32f, binding = EXITS_IMAGE_UNIT) writeonly uniform image2D exits;
layout(rgba32f, binding = ENDS_IMAGE_UNIT) writeonly uniform image2D ends;
layout(rgba32f, binding = EXIT_NORMALS_IMAGE_UNIT) writeonly uniform image2D exit_normals;
layout(rgba32f, binding = SEEN_ENDS_IMAGE_UNIT) writeonly uniform image2D seen_ends;

void main() {
    uint group = gl_WorkGroupID.y * gl_NumWorkGroups.x + gl_WorkGroupID.x;  // rows of groups
    uint slot = group * gl_WorkGroupSize.x + gl_LocalInvocationIndex;
    if (slot >= glass_texels[0]) return;
    ivec2 texel = texel_of(glass_texels[1u + slot]);
#if defined FORGET_LISTED
    const vec4 CLEAR = vec4(0.0, 0.0, 0.0, -1.0);
    imageStore(exits, texel, CLEAR);
    imageStore(ends, texel, CLEAR);
    imageStore(exit_normals, texel, CLEAR);
    imageStore(seen_ends, texel, CLEAR);
#else
    uvec4 g = geometry_at(texel);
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
#endif
}
