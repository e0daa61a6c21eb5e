#version 430
// Aware smoothing, passes 2 and 3 of 3: Gaussian-weighted sums along one axis, compiled once
// per direction (server/smoothing.py defines ROWS_PASS or COLUMNS_PASS, and the flags).
//
// ROWS_PASS: from each pixel the walk goes RADIUS pixels left and right and stops at the
// first missing link (another object, background, a depth jump, a fold, the image edge).
// Output "rows": xyz = weighted sum of normals, w = weighted mean roughness + 4 * (ROW_VALID
// | ROW_UP | ROW_DOWN), the latter the centre's vertical links.
// COLUMNS_PASS: the same walk over those row sums, RADIUS rows up and down, stopping at the
// first missing vertical link. The weighted mean of the rows' mean roughness gives blend =
// smoothstep(u_roughness_start, u_roughness_full, mean): 0 keeps the normal bit for bit
// (w = 0); otherwise the output is normalize(mix(normal, normalize(window sum), blend)) with
// w = 1.
// Both: what faces away from the centre normal is skipped. With a stride s every step is s
// pixels (the walk stays on its interleaved grid, see the prepare pass). Each invocation
// does CENTRES pixels u_stride apart along its axis: it loads what they share once into a
// private array (llvmpipe loads storage buffers lane by lane, so loads dominate), then walks
// from one centre after the other.
layout(local_size_x = LOCAL_X, local_size_y = LOCAL_Y) in;

// Taps: row y, column x at y * (u_size.x + 2 u_pad) + u_pad + x, zero in the u_pad >=
// u_stride (RADIUS + CENTRES - 1) columns either side. Rows: row y, column x at (y + u_pad)
// * u_size.x + x, zero in the u_pad rows above and below. So the walks past the image edge
// read vec4(0) (no links) without bounds checks. Normals and output: one vec4 per pixel at
// row * u_size.x + col, row 0 at the top.
#if defined(ROWS_PASS)
layout(std430, binding = TAPS_BINDING) readonly buffer Taps {
    vec4 taps[];
};
layout(std430, binding = ROWS_BINDING) writeonly buffer Rows {
    vec4 rows[];
};
uniform ivec2 u_size;
#elif defined(COLUMNS_PASS)
#include "smooth_buffers.glsl"
layout(std430, binding = ROWS_BINDING) readonly buffer Rows {
    vec4 rows[];
};
uniform float u_roughness_start;
uniform float u_roughness_full;
#else
#error "define ROWS_PASS or COLUMNS_PASS"
#endif

uniform int u_stride;
uniform int u_pad;
uniform float u_weights[RADIUS + 1];

#if defined(ROWS_PASS)
#if PIXELS_X > 16 || PIXELS_Y != 1
#error "the rows pass does 1..16 horizontally adjacent pixels per invocation"
#endif
const int CENTRES = PIXELS_X;
// A tap left of the centre needs its link to the right (towards the centre), and so on.
const int LINK_BEFORE = LINK_RIGHT;
const int LINK_AFTER = LINK_LEFT;
const int CENTRE_VALID = VALID;
#else
#if PIXELS_Y > 16 || PIXELS_X != 1
#error "the columns pass does 1..16 vertically adjacent pixels per invocation"
#endif
const int CENTRES = PIXELS_Y;
const int LINK_BEFORE = ROW_DOWN;
const int LINK_AFTER = ROW_UP;
const int CENTRE_VALID = ROW_VALID;
#endif
const int SPAN = CENTRES + 2 * RADIUS;  // the centres and what lies RADIUS either side

int flags_of(vec4 tap) {
    return int(tap.w * 0.25);
}

vec4 line[SPAN];  // along the axis: start + u_stride * (-RADIUS .. CENTRES - 1 + RADIUS)

// The weighted sums of the window around centre `centre` (0..CENTRES-1, a compile-time
// constant) for the centre normal `normal`: before the centre first, then after it.
void window_sums(
    int centre, vec3 normal, out vec3 normal_sum, out float roughness_sum, out float weight_sum
) {
    vec4 middle = line[RADIUS + centre];
    normal_sum = u_weights[0] * middle.xyz;
    roughness_sum = u_weights[0] * (middle.w - 4.0 * float(flags_of(middle)));
    weight_sum = u_weights[0];
    bool alive = true;
    for (int distance = 1; distance <= RADIUS; ++distance) {
        vec4 other = line[RADIUS + centre - distance];
        int other_flags = flags_of(other);
        alive = alive && (other_flags & LINK_BEFORE) != 0;
        bool use = alive && dot(normal, other.xyz) > 0.0;
        float weight = use ? u_weights[distance] : 0.0;
        normal_sum += weight * other.xyz;
        roughness_sum += weight * (other.w - 4.0 * float(other_flags));
        weight_sum += weight;
    }
    alive = true;
    for (int distance = 1; distance <= RADIUS; ++distance) {
        vec4 other = line[RADIUS + centre + distance];
        int other_flags = flags_of(other);
        alive = alive && (other_flags & LINK_AFTER) != 0;
        bool use = alive && dot(normal, other.xyz) > 0.0;
        float weight = use ? u_weights[distance] : 0.0;
        normal_sum += weight * other.xyz;
        roughness_sum += weight * (other.w - 4.0 * float(other_flags));
        weight_sum += weight;
    }
}

// The output of centre `centre` whose own normal is `normal` (the columns pass reads it from
// the normals; the rows pass takes it from its tap).
vec4 result(int centre, vec3 normal) {
#if defined(ROWS_PASS)
    normal = line[RADIUS + centre].xyz;
#endif
    int flags = flags_of(line[RADIUS + centre]);
    if ((flags & CENTRE_VALID) == 0) {
        return vec4(0.0);
    }
    vec3 normal_sum;
    float roughness_sum;
    float weight_sum;
    window_sums(centre, normal, normal_sum, roughness_sum, weight_sum);
#if defined(ROWS_PASS)
    int row_flags = ROW_VALID | ((flags & LINK_UP) != 0 ? ROW_UP : 0)
        | ((flags & LINK_DOWN) != 0 ? ROW_DOWN : 0);
    return vec4(normal_sum, roughness_sum / weight_sum + 4.0 * float(row_flags));
#else
    float blend = smoothstep(u_roughness_start, u_roughness_full, roughness_sum / weight_sum);
    if (blend <= 0.0) {
        return vec4(normal, 0.0);
    }
    return vec4(normalize(mix(normal, normalize(normal_sum), blend)), 1.0);
#endif
}

void main() {
    // `start`: the first centre along the axis; `across`: the row (column) walked along.
#if defined(ROWS_PASS)
    int invocation = int(gl_GlobalInvocationID.x);
    int across = int(gl_GlobalInvocationID.y);
    ivec2 extent = u_size;
#else
    int invocation = int(gl_GlobalInvocationID.y);
    int across = int(gl_GlobalInvocationID.x);
    ivec2 extent = u_size.yx;
#endif
    int start = (invocation / u_stride) * CENTRES * u_stride + invocation % u_stride;
    if (start >= extent.x || across >= extent.y) {
        return;
    }
#if defined(ROWS_PASS)
    int first = across * (u_size.x + 2 * u_pad) + u_pad + start - RADIUS * u_stride;
    for (int i = 0; i < SPAN; ++i) {
        line[i] = taps[first + i * u_stride];
    }
#else
    int first = (start + u_pad - RADIUS * u_stride) * u_size.x + across;
    for (int i = 0; i < SPAN; ++i) {
        line[i] = rows[first + i * u_stride * u_size.x];
    }
#endif
    // By hand: the compiler does not unroll a loop over the centres (the walks make it too
    // large), and the line indices must be compile-time constants.
#if defined(ROWS_PASS)
#define STORE(c, at) rows[(across + u_pad) * u_size.x + at] = result(c, vec3(0.0));
#else
#define STORE(c, at) smoothed[(at) * u_size.x + across] = \
        result(c, normals[(at) * u_size.x + across].xyz);
#endif
#define CENTRE(c) \
    if (c < CENTRES && start + c * u_stride < extent.x) { \
        STORE(c, start + c * u_stride) \
    }
    CENTRE(0) CENTRE(1) CENTRE(2) CENTRE(3) CENTRE(4) CENTRE(5) CENTRE(6) CENTRE(7)
    CENTRE(8) CENTRE(9) CENTRE(10) CENTRE(11) CENTRE(12) CENTRE(13) CENTRE(14) CENTRE(15)
}
