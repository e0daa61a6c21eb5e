#version 430
// The words of a packed frame (packing.glsl) from float layers already in memory: what
// `rwarp warp` needs for a layers.npz. The raytracer writes the same words itself while it
// traces (raytrace.glsl, PACKED_OUTPUT); both go through the functions of packing.glsl, so
// they agree bit for bit. Inputs: the float layers at bindings 3..8 in the order of
// server/raytracer.py FRAME_BUFFERS (colour and k, position and t, normal and id, reflection
// normal, reflected colour and escaped flag, reflected position). Defines: LOCAL_X, LOCAL_Y,
// SMOOTHED (reflection normals differ from the shading normals).

layout(local_size_x = LOCAL_X, local_size_y = LOCAL_Y) in;

#include "packing.glsl"

layout(std430, binding = COLOR_K_BINDING) readonly buffer ColorK { vec4 color_k[]; };
layout(std430, binding = POSITION_T_BINDING) readonly buffer PositionT { vec4 position_t[]; };
layout(std430, binding = NORMAL_ID_BINDING) readonly buffer NormalId { vec4 normal_id[]; };
layout(std430, binding = REFLECTION_NORMAL_BINDING) readonly buffer ReflectionNormal { vec4 reflection_normal[]; };
layout(std430, binding = REFLECTED_COLOR_BINDING) readonly buffer ReflectedColor { vec4 reflected_color[]; };
layout(std430, binding = REFLECTED_POSITION_BINDING) readonly buffer ReflectedPosition { vec4 reflected_position[]; };
layout(std430, binding = PACK_PLANES_BINDING) writeonly buffer Planes { uint planes[]; };

uniform ivec2 image_size;
uniform vec3 eye;

void put(int plane, int index, uint word) {
    planes[plane * image_size.x * image_size.y + index] = word;
}

void main() {
    ivec2 pixel = ivec2(gl_GlobalInvocationID.xy);
    if (any(greaterThanEqual(pixel, image_size))) return;
    int index = pixel.y * image_size.x + pixel.x;
    vec4 color = color_k[index];
    vec4 position = position_t[index];
    vec4 normal = normal_id[index];
    bool background = position.w < 0.0;
    bool reflective = !background && color.a > 0.0;
    vec4 reflected = reflected_color[index];
    bool escaped = reflective && reflected.a > 0.5;
    put(0, index, background ? 0u : pack_ids(int(normal.w), reflective, escaped));
    put(1, index, background ? 0u : pack_distance(eye, position.xyz, depth_step, depth_mantissa));
    uint shading = background ? 0u : pack_octahedral(normal.xyz);
    put(2, index, shading);
    put(3, index, pack_color(color.rgb));
#if defined SMOOTHED
    put(4, index, background ? 0u : octahedral_delta(pack_octahedral(reflection_normal[index].xyz), shading));
#endif
    put(5, index, reflective ? pack_color(reflected.rgb) : 0u);
    bool hit = reflective && !escaped;
    put(6, index, hit ? pack_distance(position.xyz, reflected_position[index].xyz, distance_step, distance_mantissa) : 0u);
}
