#version 430
// Normal smoothing mode "off": copy the normals through, mark nothing as modified.
layout(local_size_x = LOCAL_X, local_size_y = LOCAL_Y) in;

#include "smooth_buffers.glsl"

void main() {
    ivec2 pixel = ivec2(gl_GlobalInvocationID.xy);
    if (any(greaterThanEqual(pixel, u_size))) {
        return;
    }
    int at = pixel.y * u_size.x + pixel.x;
    smoothed[at] = vec4(normals[at].xyz, 0.0);
}
