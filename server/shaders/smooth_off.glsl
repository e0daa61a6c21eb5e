#version 430
// Normal smoothing mode "off": copy the normals through, mark nothing as modified.
layout(local_size_x = LOCAL_X, local_size_y = LOCAL_Y) in;

layout(rgba32f, binding = 0) uniform readonly image2D u_normal;
// Output texels, row-major like the texture (image loads are fast on llvmpipe, image
// stores are not: the host copies this buffer into the output texture).
layout(std430, binding = 0) writeonly buffer Output {
    vec4 output_texels[];
};

void store_texel(ivec2 pixel, vec4 value) {
    output_texels[pixel.y * imageSize(u_normal).x + pixel.x] = value;
}

void main() {
    ivec2 pixel = ivec2(gl_GlobalInvocationID.xy);
    if (any(greaterThanEqual(pixel, imageSize(u_normal)))) {
        return;
    }
    store_texel(pixel, vec4(imageLoad(u_normal, pixel).xyz, 0.0));
}
