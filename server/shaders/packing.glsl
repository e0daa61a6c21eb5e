// The word formats of a packed frame (common/packed_frame.py, docs/protocol.md "Words"),
// written where the values are computed. Every float operation that decides a code is
// `precise` (no fused multiply-adds), so the codes equal the numpy reference's bit for bit.
// Uniforms set by server/raytracer.py: normal_top = 2^bits - 1 of the octahedral codes,
// color_top = 2^bits - 1 of the colour codes, depth_step / distance_step = 0 for float32
// bits (rounded to depth_mantissa / distance_mantissa mantissa bits, the word holding the
// bits above the dropped ones), else the step of the logarithm codes.

uniform float normal_top;
uniform float color_top;
uniform float depth_step;
uniform float distance_step;
uniform int depth_mantissa;
uniform int distance_mantissa;

// REFLECTIVE_BIT, ESCAPED_BIT and MAX_EXPONENT come as defines from Python
// (common/packed_frame.py, word_defines), where the word formats are declared.

// Octahedral codes of a (not necessarily unit) vector: u | v << 16; the zero vector -> +Z.
uint pack_octahedral(vec3 n) {
    precise float l1 = abs(n.x) + abs(n.y) + abs(n.z);
    precise vec3 p = n / (l1 > 0.0 ? l1 : 1.0);
    float sx = p.x >= 0.0 ? 1.0 : -1.0;
    float sy = p.y >= 0.0 ? 1.0 : -1.0;
    precise float u = p.z < 0.0 ? (1.0 - abs(p.y)) * sx : p.x;
    precise float v = p.z < 0.0 ? (1.0 - abs(p.x)) * sy : p.y;
    precise vec2 code = roundEven((vec2(u, v) * 0.5 + 0.5) * normal_top);
    return uint(code.x) | (uint(code.y) << 16);
}

// r | g << 8 | b << 16 | e << 24: codes of colour / 2^e, e the smallest power of two that
// holds the largest channel (0 for colours within [0, 1]).
uint pack_color(vec3 color) {
    vec3 c = max(color, vec3(0.0));
    float largest = max(max(c.r, c.g), c.b);
    int e = 0;
    if (largest > 1.0) {
        int exponent;
        float mantissa = frexp(largest, exponent);
        e = min(mantissa == 0.5 ? exponent - 1 : exponent, MAX_EXPONENT);
    }
    precise vec3 code = roundEven(min(ldexp(c, ivec3(-e)), vec3(1.0)) * color_top);
    return uint(code.r) | (uint(code.g) << 8) | (uint(code.b) << 16) | (uint(e) << 24);
}

// |b - a| as float32 bits rounded (to nearest, ties to even) to `mantissa` mantissa bits and
// shifted down by the 23 - mantissa bits dropped, or the code of its logarithm.
uint pack_distance(vec3 a, vec3 b, float log_step, int mantissa) {
    precise vec3 d = b - a;
    precise float length_ab = sqrt(d.x * d.x + d.y * d.y + d.z * d.z);
    if (log_step > 0.0) return uint(int(roundEven(log(length_ab) / log_step)));
    uint bits = floatBitsToUint(length_ab);
    int dropped = 23 - mantissa;
    if (dropped <= 0) return bits;
    uint half_unit = 1u << (dropped - 1);
    return (bits + half_unit - 1u + ((bits >> dropped) & 1u)) >> dropped;
}

// Codes of the reflection normal minus those of the shading normal, per 16-bit field.
uint octahedral_delta(uint reflection_code, uint shading_code) {
    uint u = ((reflection_code & 0xFFFFu) - (shading_code & 0xFFFFu)) & 0xFFFFu;
    uint v = ((reflection_code >> 16) - (shading_code >> 16)) & 0xFFFFu;
    return u | (v << 16);
}

uint pack_ids(int object_id, bool reflective, bool escaped) {
    return uint(object_id + 1) | (reflective ? REFLECTIVE_BIT : 0u) | (escaped ? ESCAPED_BIT : 0u);
}
