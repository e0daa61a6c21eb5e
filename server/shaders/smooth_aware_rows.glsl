#version 430
// Aware smoothing, pass 2 of 3: Gaussian-weighted sums along each row.
//
// From each pixel the walk goes RADIUS pixels left and right and stops at the first missing
// link (another object, background, a depth jump, a fold, the image edge). Taps facing away
// from the centre normal are skipped. Output: xyz = weighted sum of normals, w = weighted
// mean roughness + 4 * (ROW_VALID | ROW_UP | ROW_DOWN), the latter the centre's vertical
// links. Each invocation does CENTRES horizontally adjacent pixels, which share their tap
// loads (1.5x faster on llvmpipe with 2 than with 1; 3 or more spill registers).
layout(local_size_x = LOCAL_X, local_size_y = LOCAL_Y) in;

layout(rgba32f, binding = 0) uniform readonly image2D u_taps;
// Output texels, row-major like the texture; the host copies them into a texture (image
// stores are slow on llvmpipe).
layout(std430, binding = 0) writeonly buffer Output {
    vec4 output_texels[];
};

uniform float u_weights[RADIUS + 1];

const int CENTRES = 2;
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

vec3 centre_normal[CENTRES];
vec3 normal_sum[CENTRES];
float roughness_sum[CENTRES];
float weight_sum[CENTRES];
bool alive[CENTRES];

// Adds the tap `offset` pixels right of the first centre to every centre it is 1..RADIUS
// pixels from (offset must be a compile-time constant after unrolling, for speed), provided
// the walk from that centre got there; `link_flag` names the tap's link towards the centres.
void add_tap(vec4 tap, int offset, int link_flag) {
    int flags = flags_of(tap);
    float roughness = tap.w - 4.0 * float(flags);
    bool link = (flags & link_flag) != 0;
    for (int centre = 0; centre < CENTRES; ++centre) {
        int distance = abs(offset - centre);
        if (distance >= 1 && distance <= RADIUS) {
            alive[centre] = alive[centre] && link;
            bool use = alive[centre] && dot(centre_normal[centre], tap.xyz) > 0.0;
            float weight = use ? u_weights[distance] : 0.0;
            normal_sum[centre] += weight * tap.xyz;
            roughness_sum[centre] += weight * roughness;
            weight_sum[centre] += weight;
        }
    }
}

void main() {
    ivec2 size = imageSize(u_taps);
    int x0 = int(gl_GlobalInvocationID.x) * CENTRES;
    int y = int(gl_GlobalInvocationID.y);
    if (x0 >= size.x || y >= size.y) {
        return;
    }
    int centre_flags[CENTRES];
    for (int centre = 0; centre < CENTRES; ++centre) {
        vec4 tap = imageLoad(u_taps, ivec2(x0 + centre, y));
        centre_flags[centre] = flags_of(tap);
        centre_normal[centre] = tap.xyz;
        normal_sum[centre] = u_weights[0] * tap.xyz;
        roughness_sum[centre] = u_weights[0] * (tap.w - 4.0 * float(centre_flags[centre]));
        weight_sum[centre] = u_weights[0];
        alive[centre] = true;
    }
    for (int offset = CENTRES - 2; offset >= -RADIUS; --offset) {
        add_tap(imageLoad(u_taps, ivec2(x0 + offset, y)), offset, LINK_RIGHT);
    }
    for (int centre = 0; centre < CENTRES; ++centre) {
        alive[centre] = true;
    }
    for (int offset = 1; offset <= CENTRES - 1 + RADIUS; ++offset) {
        add_tap(imageLoad(u_taps, ivec2(x0 + offset, y)), offset, LINK_LEFT);
    }
    for (int centre = 0; centre < CENTRES && x0 + centre < size.x; ++centre) {
        int flags = centre_flags[centre];
        int row_flags = ROW_VALID | ((flags & LINK_UP) != 0 ? ROW_UP : 0)
            | ((flags & LINK_DOWN) != 0 ? ROW_DOWN : 0);
        float mean_roughness = roughness_sum[centre] / weight_sum[centre];
        vec4 row = vec4(normal_sum[centre], mean_roughness + 4.0 * float(row_flags));
        output_texels[y * size.x + x0 + centre] = (flags & VALID) != 0 ? row : vec4(0.0);
    }
}
