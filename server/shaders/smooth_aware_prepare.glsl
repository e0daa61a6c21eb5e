#version 430
// Aware smoothing, pass 1 of 3: links to the 4 neighbours and per-pixel roughness.
//
// Two adjacent pixels are linked (lie on one continuous surface) when both are surface
// pixels of the same object id, their depths differ by at most u_depth_step times the
// nearer one, and their normals face the same side (dot > 0). Roughness is the second
// difference |n - normalize(n_left + n_right + n_up + n_down)|, using only the axes whose
// two neighbours are both linked (0 if none is): ~0 on smooth surfaces, large on bumps.
// Output "taps": xyz = normal, w = roughness + 4 * (VALID | LINK_* flags), 0 on background.
// Roughness is below 2, so both decode exactly: flags = floor(w / 4).
// "Adjacent" and "neighbour" mean u_stride pixels apart: with a stride s the pass works on
// each of the s x s interleaved grids of pixels (x mod s, y mod s fixed) on its own, as if
// it were an image of its own. Each invocation does a PIXELS_X x PIXELS_Y block of one grid
// (pixels u_stride apart), which share their loads; u_stride consecutive invocations along
// an axis take the u_stride grids at one block position.
layout(local_size_x = LOCAL_X, local_size_y = LOCAL_Y) in;

// Inputs hold one vec4 per pixel at row * u_size.x + col, row 0 at the top; pixels outside
// the image read as vec4(0) (as image loads do). The taps buffer is padded: row y, column x
// is at y * (u_size.x + 2 u_pad) + u_pad + x, and the u_pad columns either side of each row
// stay 0 so that the rows pass can walk past the image edge without bounds checks.
layout(std430, binding = NORMAL_BINDING) readonly buffer Normals {
    vec4 normal_ids[];  // xyz = normal, w = object id
};
layout(std430, binding = POSITION_BINDING) readonly buffer Positions {
    vec4 positions[];  // xyz = position, w = distance along the primary ray
};
layout(std430, binding = TAPS_BINDING) writeonly buffer Taps {
    vec4 taps[];
};

uniform ivec2 u_size;
uniform float u_depth_step;  // the tolerance for two pixels u_stride apart
uniform int u_stride;
uniform int u_pad;

#if PIXELS_X > 8 || PIXELS_Y > 4
#error "the prepare pass does blocks of up to 8 x 4 pixels per invocation"
#endif
const int SPAN_X = PIXELS_X + 2;  // the block and its border of one (strided) pixel
const int SPAN_Y = PIXELS_Y + 2;
// LINK_LEFT, LINK_RIGHT, LINK_UP, LINK_DOWN and VALID come as defines from
// server/smoothing.py (flag_defines).

vec4 normals[SPAN_X * SPAN_Y];  // xyz = normal, w = object id
float depths[SPAN_X * SPAN_Y];  // -1 on background and outside the image

bool linked(int a, int b) {
    return normals[a].w == normals[b].w && depths[b] > 0.0
        && abs(depths[b] - depths[a]) <= u_depth_step * min(depths[a], depths[b])
        && dot(normals[a].xyz, normals[b].xyz) > 0.0;
}

vec4 tap(int i, int j) {
    int at = j * SPAN_X + i;
    if (normals[at].w < 0.0 || depths[at] <= 0.0) {
        return vec4(0.0);
    }
    bool link_left = linked(at, at - 1);
    bool link_right = linked(at, at + 1);
    bool link_up = linked(at, at - SPAN_X);
    bool link_down = linked(at, at + SPAN_X);
    vec3 neighbour_sum = vec3(0.0);
    if (link_left && link_right) {
        neighbour_sum += normals[at - 1].xyz + normals[at + 1].xyz;
    }
    if (link_up && link_down) {
        neighbour_sum += normals[at - SPAN_X].xyz + normals[at + SPAN_X].xyz;
    }
    float roughness = 0.0;
    if (dot(neighbour_sum, neighbour_sum) > 0.0) {
        roughness = length(normals[at].xyz - normalize(neighbour_sum));
    }
    int flags = VALID | (link_left ? LINK_LEFT : 0) | (link_right ? LINK_RIGHT : 0)
        | (link_up ? LINK_UP : 0) | (link_down ? LINK_DOWN : 0);
    return vec4(normals[at].xyz, roughness + 4.0 * float(flags));
}

void main() {
    ivec2 invocation = ivec2(gl_GlobalInvocationID.xy);
    ivec2 phase = invocation % u_stride;
    ivec2 origin = (invocation / u_stride) * ivec2(PIXELS_X, PIXELS_Y) * u_stride + phase;
    if (any(greaterThanEqual(origin, u_size))) {
        return;
    }
    for (int j = 0; j < SPAN_Y; ++j) {
        for (int i = 0; i < SPAN_X; ++i) {
            bool corner = (i == 0 || i == SPAN_X - 1) && (j == 0 || j == SPAN_Y - 1);
            ivec2 pixel = origin + u_stride * ivec2(i - 1, j - 1);
            bool inside = all(greaterThanEqual(pixel, ivec2(0))) && all(lessThan(pixel, u_size));
            int at = pixel.y * u_size.x + pixel.x;
            if (!corner) {
                normals[j * SPAN_X + i] = inside ? normal_ids[at] : vec4(0.0);
                depths[j * SPAN_X + i] = inside ? positions[at].w : -1.0;
            }
        }
    }
    // By hand: the compiler does not unroll a loop over the block this large, and the array
    // indices must be compile-time constants.
#define TAP(i, j) \
    if (i <= PIXELS_X && j <= PIXELS_Y \
            && all(lessThan(origin + u_stride * ivec2(i - 1, j - 1), u_size))) { \
        ivec2 at = origin + u_stride * ivec2(i - 1, j - 1); \
        taps[at.y * (u_size.x + 2 * u_pad) + u_pad + at.x] = tap(i, j); \
    }
#define TAP_ROW(j) TAP(1, j) TAP(2, j) TAP(3, j) TAP(4, j) TAP(5, j) TAP(6, j) TAP(7, j) TAP(8, j)
    TAP_ROW(1) TAP_ROW(2) TAP_ROW(3) TAP_ROW(4)
}
