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
// Each invocation does a BLOCK x BLOCK square of pixels, which share their loads.
layout(local_size_x = LOCAL_X, local_size_y = LOCAL_Y) in;

layout(rgba32f, binding = 0) uniform readonly image2D u_normal;
layout(rgba32f, binding = 1) uniform readonly image2D u_position;
// Output texels, row-major like the texture; the host copies them into a texture (image
// stores are slow on llvmpipe).
layout(std430, binding = 0) writeonly buffer Output {
    vec4 output_texels[];
};

uniform float u_depth_step;

const int BLOCK = 2;
const int SPAN = BLOCK + 2;  // the block and its 1-pixel border
const int LINK_LEFT = 1;
const int LINK_RIGHT = 2;
const int LINK_UP = 4;
const int LINK_DOWN = 8;
const int VALID = 16;

vec4 normals[SPAN * SPAN];  // xyz = normal, w = object id
float depths[SPAN * SPAN];  // -1 on background and outside the image

bool linked(int a, int b) {
    return normals[a].w == normals[b].w && depths[b] > 0.0
        && abs(depths[b] - depths[a]) <= u_depth_step * min(depths[a], depths[b])
        && dot(normals[a].xyz, normals[b].xyz) > 0.0;
}

vec4 tap(int i, int j) {
    int at = j * SPAN + i;
    if (normals[at].w < 0.0 || depths[at] <= 0.0) {
        return vec4(0.0);
    }
    bool link_left = linked(at, at - 1);
    bool link_right = linked(at, at + 1);
    bool link_up = linked(at, at - SPAN);
    bool link_down = linked(at, at + SPAN);
    vec3 neighbour_sum = vec3(0.0);
    if (link_left && link_right) {
        neighbour_sum += normals[at - 1].xyz + normals[at + 1].xyz;
    }
    if (link_up && link_down) {
        neighbour_sum += normals[at - SPAN].xyz + normals[at + SPAN].xyz;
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
    ivec2 size = imageSize(u_normal);
    ivec2 origin = ivec2(gl_GlobalInvocationID.xy) * BLOCK;
    if (any(greaterThanEqual(origin, size))) {
        return;
    }
    for (int j = 0; j < SPAN; ++j) {
        for (int i = 0; i < SPAN; ++i) {
            bool corner = (i == 0 || i == SPAN - 1) && (j == 0 || j == SPAN - 1);
            ivec2 pixel = origin + ivec2(i - 1, j - 1);
            bool inside = all(greaterThanEqual(pixel, ivec2(0))) && all(lessThan(pixel, size));
            if (!corner) {
                normals[j * SPAN + i] = imageLoad(u_normal, pixel);
                depths[j * SPAN + i] = inside ? imageLoad(u_position, pixel).w : -1.0;
            }
        }
    }
    for (int j = 1; j <= BLOCK; ++j) {
        for (int i = 1; i <= BLOCK; ++i) {
            ivec2 pixel = origin + ivec2(i - 1, j - 1);
            if (all(lessThan(pixel, size))) {
                output_texels[pixel.y * size.x + pixel.x] = tap(i, j);
            }
        }
    }
}
