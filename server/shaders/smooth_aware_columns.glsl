#version 430
// Aware smoothing, pass 3 of 3: Gaussian-weighted sums of the row sums along each column,
// then the roughness-driven blend.
//
// From each pixel the walk goes RADIUS rows up and down and stops at the first missing
// vertical link; a row sum facing away from the centre normal is skipped. The weighted mean
// of the rows' mean roughness gives blend = smoothstep(u_roughness_start, u_roughness_full,
// mean): 0 keeps the normal bit for bit (w = 0); otherwise the output is
// normalize(mix(normal, normalize(window sum), blend)) with w = 1. Each invocation does
// CENTRES vertically adjacent pixels, which share their tap loads.
layout(local_size_x = LOCAL_X, local_size_y = LOCAL_Y) in;

layout(rgba32f, binding = 0) uniform readonly image2D u_normal;
layout(rgba32f, binding = 1) uniform readonly image2D u_rows;
// Output texels, row-major like the texture; the host copies them into a texture (image
// stores are slow on llvmpipe).
layout(std430, binding = 0) writeonly buffer Output {
    vec4 output_texels[];
};

uniform float u_weights[RADIUS + 1];
uniform float u_roughness_start;
uniform float u_roughness_full;

const int CENTRES = 2;
const int ROW_UP = 1;
const int ROW_DOWN = 2;
const int ROW_VALID = 4;

int flags_of(vec4 row) {
    return int(row.w * 0.25);
}

vec3 centre_normal[CENTRES];
vec3 normal_sum[CENTRES];
float roughness_sum[CENTRES];
float weight_sum[CENTRES];
bool alive[CENTRES];

// Adds the row sum `offset` rows below the first centre to every centre it is 1..RADIUS
// rows from (offset must be a compile-time constant after unrolling, for speed), provided
// the walk from that centre got there; `link_flag` names the row's link towards the centres.
void add_row(vec4 row, int offset, int link_flag) {
    int flags = flags_of(row);
    float roughness = row.w - 4.0 * float(flags);
    bool link = (flags & link_flag) != 0;
    for (int centre = 0; centre < CENTRES; ++centre) {
        int distance = abs(offset - centre);
        if (distance >= 1 && distance <= RADIUS) {
            alive[centre] = alive[centre] && link;
            bool use = alive[centre] && dot(centre_normal[centre], row.xyz) > 0.0;
            float weight = use ? u_weights[distance] : 0.0;
            normal_sum[centre] += weight * row.xyz;
            roughness_sum[centre] += weight * roughness;
            weight_sum[centre] += weight;
        }
    }
}

vec4 blended(int centre, bool valid) {
    if (!valid) {
        return vec4(0.0);
    }
    float mean_roughness = roughness_sum[centre] / weight_sum[centre];
    float blend = smoothstep(u_roughness_start, u_roughness_full, mean_roughness);
    if (blend <= 0.0) {
        return vec4(centre_normal[centre], 0.0);
    }
    vec3 smoothed = mix(centre_normal[centre], normalize(normal_sum[centre]), blend);
    return vec4(normalize(smoothed), 1.0);
}

void main() {
    ivec2 size = imageSize(u_rows);
    int x = int(gl_GlobalInvocationID.x);
    int y0 = int(gl_GlobalInvocationID.y) * CENTRES;
    if (x >= size.x || y0 >= size.y) {
        return;
    }
    bool valid[CENTRES];
    for (int centre = 0; centre < CENTRES; ++centre) {
        vec4 row = imageLoad(u_rows, ivec2(x, y0 + centre));
        int flags = flags_of(row);
        valid[centre] = (flags & ROW_VALID) != 0;
        centre_normal[centre] = imageLoad(u_normal, ivec2(x, y0 + centre)).xyz;
        normal_sum[centre] = u_weights[0] * row.xyz;
        roughness_sum[centre] = u_weights[0] * (row.w - 4.0 * float(flags));
        weight_sum[centre] = u_weights[0];
        alive[centre] = true;
    }
    for (int offset = CENTRES - 2; offset >= -RADIUS; --offset) {
        add_row(imageLoad(u_rows, ivec2(x, y0 + offset)), offset, ROW_DOWN);
    }
    for (int centre = 0; centre < CENTRES; ++centre) {
        alive[centre] = true;
    }
    for (int offset = 1; offset <= CENTRES - 1 + RADIUS; ++offset) {
        add_row(imageLoad(u_rows, ivec2(x, y0 + offset)), offset, ROW_UP);
    }
    for (int centre = 0; centre < CENTRES && y0 + centre < size.y; ++centre) {
        output_texels[(y0 + centre) * size.x + x] = blended(centre, valid[centre]);
    }
}
