#version 430
// Aware smoothing, pass 2 of 3: Gaussian-weighted sums along each row.
//
// From each pixel the walk goes RADIUS pixels left and right and stops at the first missing
// link (another object, background, a depth jump, a fold, the image edge). Taps facing away
// from the centre normal are skipped. Output: xyz = weighted sum of normals, w = weighted
// mean roughness + 4 * (ROW_VALID | ROW_UP | ROW_DOWN), the latter the centre's vertical
// links. With a stride s every step is s pixels (the walk stays on its interleaved grid, see
// the prepare pass). Each invocation does CENTRES pixels u_stride apart along a row: it loads
// the taps they share once into a private array (llvmpipe loads storage buffers lane by
// lane, so loads dominate), then walks from one centre after the other.
layout(local_size_x = LOCAL_X, local_size_y = LOCAL_Y) in;

// Taps: row y, column x at y * (u_size.x + 2 u_pad) + u_pad + x, zero in the u_pad >=
// u_stride (RADIUS + CENTRES - 1) columns either side, so the walks past the image edge read
// vec4(0) (no links) without bounds checks. Rows: row y, column x at (y + u_pad) * u_size.x
// + x; the u_pad rows above and below the image stay 0 for the columns pass.
layout(std430, binding = TAPS_BINDING) readonly buffer Taps {
    vec4 taps[];
};
layout(std430, binding = ROWS_BINDING) writeonly buffer Rows {
    vec4 rows[];
};

uniform ivec2 u_size;
uniform int u_stride;
uniform int u_pad;
uniform float u_weights[RADIUS + 1];

#if PIXELS_X > 16 || PIXELS_Y != 1
#error "the rows pass does 1..16 horizontally adjacent pixels per invocation"
#endif
const int CENTRES = PIXELS_X;
const int SPAN = CENTRES + 2 * RADIUS;  // the centres and the taps RADIUS either side
const int LINK_LEFT = 1;
const int LINK_RIGHT = 2;
const int LINK_UP = 4;
const int LINK_DOWN = 8;
const int VALID = 16;
const int ROW_UP = 1;
const int ROW_DOWN = 2;
const int ROW_VALID = 4;

int flags_of(vec4 tap) {
    return int(tap.w * 0.25);
}

vec4 line[SPAN];  // taps x0 + u_stride * (-RADIUS .. CENTRES - 1 + RADIUS)

// The row sum of centre `centre` (0..CENTRES-1), a compile-time constant.
vec4 row_sum(int centre) {
    vec4 tap = line[RADIUS + centre];
    int flags = flags_of(tap);
    vec3 normal = tap.xyz;
    vec3 normal_sum = u_weights[0] * tap.xyz;
    float roughness_sum = u_weights[0] * (tap.w - 4.0 * float(flags));
    float weight_sum = u_weights[0];
    // Left first (each tap needs its link to the right, towards the centre), then right.
    bool alive = true;
    for (int distance = 1; distance <= RADIUS; ++distance) {
        vec4 other = line[RADIUS + centre - distance];
        int other_flags = flags_of(other);
        alive = alive && (other_flags & LINK_RIGHT) != 0;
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
        alive = alive && (other_flags & LINK_LEFT) != 0;
        bool use = alive && dot(normal, other.xyz) > 0.0;
        float weight = use ? u_weights[distance] : 0.0;
        normal_sum += weight * other.xyz;
        roughness_sum += weight * (other.w - 4.0 * float(other_flags));
        weight_sum += weight;
    }
    int row_flags = ROW_VALID | ((flags & LINK_UP) != 0 ? ROW_UP : 0)
        | ((flags & LINK_DOWN) != 0 ? ROW_DOWN : 0);
    vec4 row = vec4(normal_sum, roughness_sum / weight_sum + 4.0 * float(row_flags));
    return (flags & VALID) != 0 ? row : vec4(0.0);
}

void main() {
    int invocation = int(gl_GlobalInvocationID.x);
    int x0 = (invocation / u_stride) * CENTRES * u_stride + invocation % u_stride;
    int y = int(gl_GlobalInvocationID.y);
    if (x0 >= u_size.x || y >= u_size.y) {
        return;
    }
    int first = y * (u_size.x + 2 * u_pad) + u_pad + x0 - RADIUS * u_stride;  // line[0]
    for (int i = 0; i < SPAN; ++i) {
        line[i] = taps[first + i * u_stride];
    }
    // By hand: the compiler does not unroll a loop over the centres (the walks make it too
    // large), and the line indices must be compile-time constants.
#define CENTRE(c) \
    if (c < CENTRES && x0 + c * u_stride < u_size.x) { \
        rows[(y + u_pad) * u_size.x + x0 + c * u_stride] = row_sum(c); \
    }
    CENTRE(0) CENTRE(1) CENTRE(2) CENTRE(3) CENTRE(4) CENTRE(5) CENTRE(6) CENTRE(7)
    CENTRE(8) CENTRE(9) CENTRE(10) CENTRE(11) CENTRE(12) CENTRE(13) CENTRE(14) CENTRE(15)
}
