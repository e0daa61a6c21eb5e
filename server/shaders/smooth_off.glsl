#version 430
// Normal smoothing mode "off": copy the normals through, mark nothing as modified.
// Buffers hold one vec4 per pixel at row * u_size.x + col, row 0 at the top.
layout(local_size_x = LOCAL_X, local_size_y = LOCAL_Y) in;

layout(std430, binding = NORMAL_BINDING) readonly buffer Normals {
    vec4 normals[];  // xyz = normal, w = object id
};
layout(std430, binding = SMOOTHED_BINDING) writeonly buffer Smoothed {
    vec4 smoothed[];
};

uniform ivec2 u_size;

void main() {
    ivec2 pixel = ivec2(gl_GlobalInvocationID.xy);
    if (any(greaterThanEqual(pixel, u_size))) {
        return;
    }
    int at = pixel.y * u_size.x + pixel.x;
    smoothed[at] = vec4(normals[at].xyz, 0.0);
}
