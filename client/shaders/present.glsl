#version 430
// Draws a rectangle of the window: the warped frame (DRAW_WARP, read from the warp's colour
// storage buffer, one vec4 per pixel, row 0 at the top) or the overlay (DRAW_OVERLAY, an
// RGBA texture uploaded top row first). No vertex buffer: a 4-vertex triangle strip.
// rect: the rectangle in normalised device coordinates (left, bottom, right, top).
uniform vec4 rect;

#if defined VERTEX_SHADER
out vec2 uv;  // (0, 0) bottom left .. (1, 1) top right of the rectangle
void main() {
    uv = vec2(gl_VertexID & 1, gl_VertexID >> 1);
    gl_Position = vec4(mix(rect.xy, rect.zw, uv), 0.0, 1.0);
}

#elif defined FRAGMENT_SHADER
in vec2 uv;
out vec4 frag_color;

#if defined DRAW_WARP
layout(std430, binding = WARP_COLOR_BINDING) readonly buffer WarpColor { vec4 warp_color[]; };
uniform ivec2 image_size;
void main() {
    // Nearest pixel; the same rule as the PNGs: clip to [0, 1], no gamma.
    ivec2 pixel = min(ivec2(uv * vec2(image_size)), image_size - 1);
    int row = image_size.y - 1 - pixel.y;
    frag_color = vec4(clamp(warp_color[row * image_size.x + pixel.x].rgb, 0.0, 1.0), 1.0);
}
#elif defined DRAW_OVERLAY
uniform sampler2D overlay;
void main() {
    frag_color = texture(overlay, vec2(uv.x, 1.0 - uv.y));
}
#endif
#endif
