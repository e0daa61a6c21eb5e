#version 430
// Two references (WarpSettings.references == 2): the previous reference was warped first and
// its result copied to the previous_* buffers; the newest's is in the outputs. Per display
// pixel, keep the newest's unless the previous one's is better by this order:
//   1. coverage: a splatted pixel beats a filled one, a filled one an undefined one (the
//      previous reference saw what the newest misses: a disocclusion, the periphery);
//   2. where both splatted a reflective pixel, a converged search beats a failed one and,
//      both failed, the smaller final angle wins.
// A pixel taken from the previous reference carries PREVIOUS_BIT in its status. The scene
// is static, so a surface the previous reference saw is still there unless the newest saw
// something in front of it, and then the newest splatted the pixel itself.
// Defines: LOCAL_X, LOCAL_Y, the status values and the bindings.

layout(local_size_x = LOCAL_X, local_size_y = LOCAL_Y) in;

layout(std430, binding = STATUS_BINDING) buffer Status { uint status[]; };
layout(std430, binding = COLOR_BINDING) buffer Output { vec4 output_color[]; };
layout(std430, binding = DIAGNOSTICS_BINDING) buffer Diagnostics { vec4 diagnostics[]; };
layout(std430, binding = PREVIOUS_STATUS_BINDING) readonly buffer PreviousStatus { uint previous_status[]; };
layout(std430, binding = PREVIOUS_COLOR_BINDING) readonly buffer PreviousColor { vec4 previous_color[]; };
layout(std430, binding = PREVIOUS_DIAGNOSTICS_BINDING) readonly buffer PreviousDiagnostics { vec4 previous_diagnostics[]; };

uniform ivec2 out_size;

// SPLATTED 0 < FILLED 1 < UNDEFINED 2: the coverage bits of a status word.
uint coverage_of(uint word) { return word & (FILLED | UNDEFINED); }

void main() {
    ivec2 pixel = ivec2(gl_GlobalInvocationID.xy);
    if (any(greaterThanEqual(pixel, out_size))) return;
    int here = pixel.y * out_size.x + pixel.x;
    uint newest = status[here];
    uint previous = previous_status[here];
    uint coverage_newest = coverage_of(newest);
    uint coverage_previous = coverage_of(previous);
    bool take = coverage_previous < coverage_newest;
    if (!take && coverage_previous == SPLATTED && coverage_newest == SPLATTED) {
        vec4 mine = diagnostics[here];
        vec4 theirs = previous_diagnostics[here];
        bool both_reflective = mine.w > 0.5 && theirs.w > 0.5;
        bool newest_failed = (newest & FAILED_BIT) != 0u;
        bool previous_failed = (previous & FAILED_BIT) != 0u;
        take = both_reflective && newest_failed && (!previous_failed || theirs.y < mine.y);
    }
    if (!take) return;
    status[here] = previous | PREVIOUS_BIT;
    output_color[here] = previous_color[here];
    diagnostics[here] = previous_diagnostics[here];
}
