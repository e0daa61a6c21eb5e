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
//
// Each invocation does a PIXELS_X x PIXELS_Y block and walks all its pixels together, step
// by step: the +col sample of a pixel at step s is the +col sample of its right neighbour at
// step s - 1, and so on, so per step and block row only the two samples entering the block's
// reach are loaded (the same for block columns). llvmpipe loads storage buffers lane by
// lane, so loads dominate.
layout(local_size_x = LOCAL_X, local_size_y = LOCAL_Y) in;

#include "smooth_buffers.glsl"

// WALK_STEPS, EQUAL_NEIGHBOUR, BACKGROUND_LENGTH, REPEATED_SAMPLE, PERPENDICULAR_DOT and
// PERPENDICULAR_WEIGHT come as defines from server/smoothing.py (flag_defines).
const int PIXELS = PIXELS_X * PIXELS_Y;

ivec2 origin;

vec3 clamped_normal(int x, int y) {
    ivec2 clamped = clamp(origin + ivec2(x, y), ivec2(0), u_size - 1);
    return normals[clamped.y * u_size.x + clamped.x].xyz;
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

// The current samples of pixel p = j * PIXELS_X + i on the four axes; every index is a
// compile-time constant after unrolling.
vec3 down[PIXELS];  // +row
vec3 up[PIXELS];  // -row
vec3 right[PIXELS];  // +col
vec3 left[PIXELS];  // -col
vec3 accumulated[PIXELS];

// Moves the samples one step outwards: inside the block from the neighbour, at its edge
// from the buffer.
void advance(int step) {
    for (int j = 0; j < PIXELS_Y; ++j) {
        for (int i = 0; i < PIXELS_X; ++i) {
            int p = j * PIXELS_X + i;
            right[p] = i + 1 < PIXELS_X ? right[p + 1] : clamped_normal(i + step, j);
        }
        for (int i = PIXELS_X - 1; i >= 0; --i) {
            int p = j * PIXELS_X + i;
            left[p] = i > 0 ? left[p - 1] : clamped_normal(i - step, j);
        }
    }
    for (int i = 0; i < PIXELS_X; ++i) {
        for (int j = 0; j < PIXELS_Y; ++j) {
            int p = j * PIXELS_X + i;
            down[p] = j + 1 < PIXELS_Y ? down[p + PIXELS_X] : clamped_normal(i, j + step);
        }
        for (int j = PIXELS_Y - 1; j >= 0; --j) {
            int p = j * PIXELS_X + i;
            up[p] = j > 0 ? up[p - PIXELS_X] : clamped_normal(i, j - step);
        }
    }
}

void main() {
    origin = ivec2(gl_GlobalInvocationID.xy) * ivec2(PIXELS_X, PIXELS_Y);
    if (any(greaterThanEqual(origin, u_size))) {
        return;
    }
    vec3 centre[PIXELS];
    vec3 previous[4 * PIXELS];  // [4 p + a]: the sample of pixel p on axis a at the last step
    bool done[PIXELS];
    for (int p = 0; p < PIXELS; ++p) {
        centre[p] = clamped_normal(p % PIXELS_X, p / PIXELS_X);
        down[p] = centre[p];
        up[p] = centre[p];
        right[p] = centre[p];
        left[p] = centre[p];
    }
    advance(1);
    // Step 1: a pixel with a 4-neighbour equal to it is left alone; the "previous" samples
    // are the normalized neighbours.
    for (int p = 0; p < PIXELS; ++p) {
        accumulated[p] = safe_normalize(centre[p]);
        vec3 samples[4] = vec3[4](down[p], up[p], right[p], left[p]);
        float weights[4];
        bool has_equal_neighbour = false;
        for (int a = 0; a < 4; ++a) {
            vec3 normalized = safe_normalize(samples[a]);
            has_equal_neighbour = has_equal_neighbour
                || length(accumulated[p] - normalized) <= EQUAL_NEIGHBOUR;
            weights[a] = walk_weight(samples[a], normalized, accumulated[p]);
            previous[4 * p + a] = samples[a];
        }
        done[p] = has_equal_neighbour || length(centre[p]) < BACKGROUND_LENGTH;
        // The thesis's swap: the +col weight scales the -col sample and vice versa.
        accumulated[p] = accumulated[p] + samples[0] * weights[0] + samples[1] * weights[1]
            + samples[3] * weights[2] + samples[2] * weights[3];
    }
    for (int step = 2; step <= WALK_STEPS; ++step) {
        advance(step);
        for (int p = 0; p < PIXELS; ++p) {
            vec3 samples[4] = vec3[4](down[p], up[p], right[p], left[p]);
            float weights[4];
            for (int a = 0; a < 4; ++a) {
                weights[a] = walk_weight(samples[a], previous[4 * p + a], accumulated[p]);
                previous[4 * p + a] = samples[a];
            }
            accumulated[p] = accumulated[p] + samples[0] * weights[0]
                + samples[1] * weights[1] + samples[3] * weights[2] + samples[2] * weights[3];
        }
    }
    for (int p = 0; p < PIXELS; ++p) {
        ivec2 pixel = origin + ivec2(p % PIXELS_X, p / PIXELS_X);
        if (all(lessThan(pixel, u_size))) {
            vec4 result = vec4(normalize(accumulated[p]), 1.0);
            if (done[p]) {
                result = length(centre[p]) < BACKGROUND_LENGTH ? vec4(0.0) : vec4(centre[p], 0.0);
            }
            smoothed[pixel.y * u_size.x + pixel.x] = result;
        }
    }
}
