#version 430
// Normal smoothing mode "thesis": the four-axis walk of the 2015 thesis, flaws included.
//
// A pixel with a 4-neighbour equal to it is left alone. Otherwise samples 1..WALK_STEPS
// pixels away along +row, -row, +col and -col are added to a running sum. Each sample weighs
// 1, or 0 if it is background or repeats the previous sample on its axis, or 0.25 if the
// running (unnormalised) sum is near-perpendicular to it; the last matching rule wins. As in
// the original, the weight found for the +col sample multiplies the -col sample and vice
// versa, object ids are ignored (normals bleed across borders) and samples outside the image
// are clamped to the edge. Only xyz is a normal; w carries the object id and is not used.
layout(local_size_x = LOCAL_X, local_size_y = LOCAL_Y) in;

layout(rgba32f, binding = 0) uniform readonly image2D u_normal;
// Output texels, row-major like the texture (image loads are fast on llvmpipe, image
// stores are not: the host copies this buffer into the output texture).
layout(std430, binding = 0) writeonly buffer Output {
    vec4 output_texels[];
};

const int WALK_STEPS = 15;
const float EQUAL_NEIGHBOUR = 1e-4;
const float BACKGROUND_LENGTH = 1e-3;
const float REPEATED_SAMPLE = 1e-6;
const float PERPENDICULAR_DOT = 0.1;
const float PERPENDICULAR_WEIGHT = 0.25;

ivec2 image_size;

vec3 clamped_normal(ivec2 pixel) {
    return imageLoad(u_normal, clamp(pixel, ivec2(0), image_size - 1)).xyz;
}

vec3 safe_normalize(vec3 v) {
    float len = length(v);
    return len > 0.0 ? v / len : vec3(0.0);
}

float walk_weight(vec3 sample_normal, vec3 previous, vec3 accumulated) {
    float weight = 1.0;
    if (length(sample_normal) < BACKGROUND_LENGTH) {
        weight = 0.0;
    }
    if (length(previous - sample_normal) < REPEATED_SAMPLE) {
        weight = 0.0;
    }
    if (dot(accumulated, sample_normal) <= PERPENDICULAR_DOT) {
        weight = PERPENDICULAR_WEIGHT;
    }
    return weight;
}

void store_texel(ivec2 pixel, vec4 value) {
    output_texels[pixel.y * imageSize(u_normal).x + pixel.x] = value;
}

void main() {
    ivec2 pixel = ivec2(gl_GlobalInvocationID.xy);
    image_size = imageSize(u_normal);
    if (any(greaterThanEqual(pixel, image_size))) {
        return;
    }
    vec3 centre = imageLoad(u_normal, pixel).xyz;
    if (length(centre) < BACKGROUND_LENGTH) {
        store_texel(pixel, vec4(0.0));
        return;
    }
    // Axis order: +row, -row, +col, -col.
    const ivec2 axes[4] = ivec2[4](ivec2(0, 1), ivec2(0, -1), ivec2(1, 0), ivec2(-1, 0));
    vec3 accumulated = safe_normalize(centre);
    vec3 previous[4];
    bool has_equal_neighbour = false;
    for (int a = 0; a < 4; ++a) {
        previous[a] = safe_normalize(clamped_normal(pixel + axes[a]));
        has_equal_neighbour = has_equal_neighbour
            || length(accumulated - previous[a]) <= EQUAL_NEIGHBOUR;
    }
    if (has_equal_neighbour) {
        store_texel(pixel, vec4(centre, 0.0));
        return;
    }
    for (int step = 1; step <= WALK_STEPS; ++step) {
        vec3 samples[4];
        float weights[4];
        for (int a = 0; a < 4; ++a) {
            samples[a] = clamped_normal(pixel + axes[a] * step);
            weights[a] = walk_weight(samples[a], previous[a], accumulated);
            previous[a] = samples[a];
        }
        // The thesis's swap: the +col weight scales the -col sample and vice versa.
        accumulated = accumulated + samples[0] * weights[0] + samples[1] * weights[1]
            + samples[3] * weights[2] + samples[2] * weights[3];
    }
    store_texel(pixel, vec4(normalize(accumulated), 1.0));
}
