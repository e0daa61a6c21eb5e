#version 430
// Aware smoothing, pass 3 of 3: Gaussian-weighted sums of the row sums along each column,
// then the roughness-driven blend.
//
// From each pixel the walk goes RADIUS rows up and down and stops at the first missing
// vertical link; a row sum facing away from the centre normal is skipped. The weighted mean
// of the rows' mean roughness gives blend = smoothstep(u_roughness_start, u_roughness_full,
// mean): 0 keeps the normal bit for bit (w = 0); otherwise the output is
// normalize(mix(normal, normalize(window sum), blend)) with w = 1. With a stride s every
// step is s rows (the walk stays on its interleaved grid, see the prepare pass). Each
// invocation does CENTRES pixels u_stride apart along a column: it loads the row sums they
// share once into a private array (llvmpipe loads storage buffers lane by lane, so loads
// dominate), then walks from one centre after the other.
layout(local_size_x = LOCAL_X, local_size_y = LOCAL_Y) in;

// Normals and output: one vec4 per pixel at row * u_size.x + col, row 0 at the top. Rows:
// row y, column x at (y + u_pad) * u_size.x + x, zero in the u_pad >= u_stride (RADIUS +
// CENTRES - 1) rows above and below the image, so the walks past the image edge read
// vec4(0) (no links) without bounds checks.
layout(std430, binding = NORMAL_BINDING) readonly buffer Normals {
    vec4 normal_ids[];  // xyz = normal, w = object id
};
layout(std430, binding = ROWS_BINDING) readonly buffer Rows {
    vec4 rows[];
};
layout(std430, binding = SMOOTHED_BINDING) writeonly buffer Smoothed {
    vec4 smoothed[];
};

uniform ivec2 u_size;
uniform int u_stride;
uniform int u_pad;
uniform float u_weights[RADIUS + 1];
uniform float u_roughness_start;
uniform float u_roughness_full;

#if PIXELS_Y > 16 || PIXELS_X != 1
#error "the columns pass does 1..16 vertically adjacent pixels per invocation"
#endif
const int CENTRES = PIXELS_Y;
const int SPAN = CENTRES + 2 * RADIUS;  // the centres and the row sums RADIUS either side
const int ROW_UP = 1;
const int ROW_DOWN = 2;
const int ROW_VALID = 4;

int flags_of(vec4 row) {
    return int(row.w * 0.25);
}

vec4 line[SPAN];  // row sums y0 + u_stride * (-RADIUS .. CENTRES - 1 + RADIUS)

// The output of centre `centre` (0..CENTRES-1, a compile-time constant) with normal
// `normal`.
vec4 blended(int centre, vec3 normal) {
    vec4 row = line[RADIUS + centre];
    int flags = flags_of(row);
    if ((flags & ROW_VALID) == 0) {
        return vec4(0.0);
    }
    vec3 normal_sum = u_weights[0] * row.xyz;
    float roughness_sum = u_weights[0] * (row.w - 4.0 * float(flags));
    float weight_sum = u_weights[0];
    // Up first (each row sum needs its link down, towards the centre), then down.
    bool alive = true;
    for (int distance = 1; distance <= RADIUS; ++distance) {
        vec4 other = line[RADIUS + centre - distance];
        int other_flags = flags_of(other);
        alive = alive && (other_flags & ROW_DOWN) != 0;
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
        alive = alive && (other_flags & ROW_UP) != 0;
        bool use = alive && dot(normal, other.xyz) > 0.0;
        float weight = use ? u_weights[distance] : 0.0;
        normal_sum += weight * other.xyz;
        roughness_sum += weight * (other.w - 4.0 * float(other_flags));
        weight_sum += weight;
    }
    float blend = smoothstep(u_roughness_start, u_roughness_full, roughness_sum / weight_sum);
    if (blend <= 0.0) {
        return vec4(normal, 0.0);
    }
    return vec4(normalize(mix(normal, normalize(normal_sum), blend)), 1.0);
}

void main() {
    int x = int(gl_GlobalInvocationID.x);
    int invocation = int(gl_GlobalInvocationID.y);
    int y0 = (invocation / u_stride) * CENTRES * u_stride + invocation % u_stride;
    if (x >= u_size.x || y0 >= u_size.y) {
        return;
    }
    int first = (y0 + u_pad - RADIUS * u_stride) * u_size.x + x;  // rows index of line[0]
    for (int i = 0; i < SPAN; ++i) {
        line[i] = rows[first + i * u_stride * u_size.x];
    }
    // By hand: the compiler does not unroll a loop over the centres (the walks make it too
    // large), and the line indices must be compile-time constants.
#define CENTRE(c) \
    if (c < CENTRES && y0 + c * u_stride < u_size.y) { \
        int at = (y0 + c * u_stride) * u_size.x + x; \
        smoothed[at] = blended(c, normal_ids[at].xyz); \
    }
    CENTRE(0) CENTRE(1) CENTRE(2) CENTRE(3) CENTRE(4) CENTRE(5) CENTRE(6) CENTRE(7)
    CENTRE(8) CENTRE(9) CENTRE(10) CENTRE(11) CENTRE(12) CENTRE(13) CENTRE(14) CENTRE(15)
}
