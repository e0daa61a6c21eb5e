#version 430
// Hole filling after the diffuse splat, one invocation per display pixel. A pixel no point
// reached takes the reference index of a splatted pixel within FILL_RADIUS: the one whose
// depth is nearest the camera (FILL_NEAREST, as LRR14 propose) or farthest from it
// (FILL_FARTHEST: disocclusions usually reveal the background), the closer one on ties.
// Writes the resolved source index (0xFFFFFFFF where none) and a status per pixel.
// Defines: LOCAL_X, LOCAL_Y, FILL_RADIUS (0 disables filling), FILL_NEAREST or FILL_FARTHEST.

layout(local_size_x = LOCAL_X, local_size_y = LOCAL_Y) in;

layout(std430, binding = 8) readonly buffer DiffuseDepth { uint diffuse_depth[]; };
layout(std430, binding = 9) readonly buffer DiffuseIndex { uint diffuse_index[]; };
layout(std430, binding = 12) writeonly buffer Source { uint source_index[]; };
layout(std430, binding = 13) writeonly buffer Status { uint status[]; };

uniform ivec2 out_size;

const uint NONE = 0xFFFFFFFFu;
const uint SPLATTED = 0u;
const uint FILLED = 1u;
const uint UNDEFINED = 2u;

void main() {
    ivec2 pixel = ivec2(gl_GlobalInvocationID.xy);
    if (any(greaterThanEqual(pixel, out_size))) return;
    int here = pixel.y * out_size.x + pixel.x;
    uint own = diffuse_index[here];
    if (own != NONE) {
        source_index[here] = own;
        status[here] = SPLATTED;
        return;
    }
    uint best_index = NONE;
    uint best_key = 0u;
    int best_distance = 1 << 30;
    for (int dy = -FILL_RADIUS; dy <= FILL_RADIUS; ++dy) {
        for (int dx = -FILL_RADIUS; dx <= FILL_RADIUS; ++dx) {
            ivec2 other = pixel + ivec2(dx, dy);
            if (any(lessThan(other, ivec2(0))) || any(greaterThanEqual(other, out_size))) continue;
            int there = other.y * out_size.x + other.x;
            uint index = diffuse_index[there];
            if (index == NONE) continue;
            uint key = diffuse_depth[there];
            int distance = dx * dx + dy * dy;
#if defined FILL_NEAREST
            bool better = best_index == NONE || key < best_key || (key == best_key && distance < best_distance);
#else
            bool better = best_index == NONE || key > best_key || (key == best_key && distance < best_distance);
#endif
            if (better) {
                best_index = index;
                best_key = key;
                best_distance = distance;
            }
        }
    }
    source_index[here] = best_index;
    status[here] = best_index == NONE ? UNDEFINED : FILLED;
}
