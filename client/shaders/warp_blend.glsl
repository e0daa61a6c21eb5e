#version 430
// Final colour of every display pixel, one invocation per pixel.
// METHOD_STALE: the reference composite shown unwarped (plain video streaming): the display
// camera's view through the reference pose, cropping away any guard band.
// METHOD_DIFFUSE: the reference composite at the warped source (depth reprojection only).
// METHOD_FULL: (1 - k) * warped diffuse + k * reflected colour found by a per-pixel search
// over reference coordinates uv for the reflection seen from the current eye:
//   r = reflect(normalize(x' - eye), n') at the warped point x' with mirror normal n';
//   candidate uv is good when the direction from x' to the reference reflected position at
//   uv (bilinear over directions, so points at infinity mix correctly) matches r.
// Start: the diffuse source uvDiff and the reflection splat's uvRef weighted by each
// other's error (uvDiff alone when they tie); then up to MAX_STEPS steps of the chosen rule
// with one-pixel finite differences, stopping once the angle is below the threshold and
// keeping the best uv seen. Pixels that never reach the threshold are "failed" and use the
// best uv found.
// Pixels no warped point reached show the stale image there (and are counted as undefined).
// Defines: LOCAL_X, LOCAL_Y, METHOD_STALE, METHOD_DIFFUSE or METHOD_FULL; for FULL: MAX_STEPS,
// STEP_GAUSS_NEWTON | STEP_NORMALIZED | STEP_THESIS, EARLY_EXIT (0/1), RESTORE_DETAIL (0/1).

layout(local_size_x = LOCAL_X, local_size_y = LOCAL_Y) in;

layout(std430, binding = 0) readonly buffer RefPosition { vec4 ref_position[]; };
layout(std430, binding = 1) readonly buffer RefNormal { vec4 ref_normal[]; };       // mirror normal, k
layout(std430, binding = 2) readonly buffer RefReflected { vec4 ref_reflected[]; };
layout(std430, binding = 3) readonly buffer RefDiffuse { vec4 ref_diffuse[]; };     // rgb, object id
layout(std430, binding = 4) readonly buffer RefReflectedColor { vec4 ref_reflected_color[]; };
layout(std430, binding = 5) readonly buffer RefFinal { vec4 ref_final[]; };
layout(std430, binding = 6) readonly buffer RefShadingNormal { vec4 ref_shading_normal[]; };  // unsmoothed
layout(std430, binding = 11) readonly buffer ReflectionIndex { uint reflection_index[]; };
layout(std430, binding = 12) readonly buffer Source { uint source_index[]; };
layout(std430, binding = 13) buffer Status { uint status[]; };
layout(std430, binding = 14) writeonly buffer Output { vec4 output_color[]; };
// x: search steps taken, y: final angle (radians), z: 1 if the search failed, w: 1 if reflective
layout(std430, binding = 15) writeonly buffer Diagnostics { vec4 diagnostics[]; };

uniform ivec2 ref_size;
uniform ivec2 out_size;
uniform vec3 eye;
uniform vec2 stale_scale;      // display NDC -> reference NDC at the reference pose
uniform float threshold_chord;  // 2 sin(threshold / 2): chord length of the angle threshold
uniform float max_step;         // trust-region radius in reference pixels
uniform float thesis_rate;      // STEP_THESIS: uv step = -rate * gradient (uv in [0, 1])

const uint NONE = 0xFFFFFFFFu;
const uint FAILED_BIT = 4u;
const float INVALID = 4.0;  // larger than any chord between unit vectors

// The reference composite at the display pixel, seen from the reference pose (black where the
// display sees past the reference's edge).
vec3 stale_color(ivec2 pixel) {
    vec2 ndc = vec2((float(pixel.x) + 0.5) / float(out_size.x) * 2.0 - 1.0,
                    1.0 - (float(pixel.y) + 0.5) / float(out_size.y) * 2.0);
    vec2 ref_ndc = ndc * stale_scale;
    if (any(greaterThan(abs(ref_ndc), vec2(1.0)))) return vec3(0.0);
    ivec2 texel = ivec2(floor(vec2(ref_ndc.x + 1.0, 1.0 - ref_ndc.y) * 0.5 * vec2(ref_size)));
    texel = clamp(texel, ivec2(0), ref_size - 1);
    return ref_final[texel.y * ref_size.x + texel.x].rgb;
}

#if defined METHOD_FULL
vec3 surface_point;  // x' of the current pixel

// Direction from x' toward the reflected hit of reference texel t (a direction if escaped);
// zero for texels that do not reflect.
vec3 texel_direction(ivec2 t) {
    int index = t.y * ref_size.x + t.x;
    if (ref_normal[index].w <= 0.0) return vec3(0.0);
    vec4 hit = ref_reflected[index];
    return hit.w == 0.0 ? hit.xyz : normalize(hit.xyz - surface_point);
}

// Bilinear interpolation of texel directions at continuous uv (texel centres at +0.5),
// renormalised over the reflective texels; returns the four texels' weights too. Texels
// with zero weight are not read, so look-ups at texel centres cost one texel.
vec3 direction_at(vec2 uv, out ivec2 base, out vec4 weights) {
    vec2 p = clamp(uv - 0.5, vec2(0.0), vec2(ref_size - 1));
    base = ivec2(floor(p));
    vec2 f = p - vec2(base);
    ivec2 far_corner = min(base + 1, ref_size - 1);
    weights = vec4((1.0 - f.x) * (1.0 - f.y), f.x * (1.0 - f.y), (1.0 - f.x) * f.y, f.x * f.y);
    vec3 d00 = weights.x > 0.0 ? texel_direction(base) : vec3(0.0);
    vec3 d10 = weights.y > 0.0 ? texel_direction(ivec2(far_corner.x, base.y)) : vec3(0.0);
    vec3 d01 = weights.z > 0.0 ? texel_direction(ivec2(base.x, far_corner.y)) : vec3(0.0);
    vec3 d11 = weights.w > 0.0 ? texel_direction(far_corner) : vec3(0.0);
    vec4 valid = vec4(dot(d00, d00) > 0.0, dot(d10, d10) > 0.0, dot(d01, d01) > 0.0, dot(d11, d11) > 0.0);
    weights *= valid;
    float total = weights.x + weights.y + weights.z + weights.w;
    if (total <= 0.0) return vec3(0.0);
    weights /= total;
    return normalize(weights.x * d00 + weights.y * d10 + weights.z * d01 + weights.w * d11);
}

float chord_error(vec2 uv, vec3 r) {
    ivec2 base;
    vec4 weights;
    vec3 d = direction_at(uv, base, weights);
    return dot(d, d) > 0.0 ? length(d - r) : INVALID;
}

vec3 reflected_color_at(vec2 uv) {
    ivec2 base;
    vec4 weights;
    direction_at(uv, base, weights);
    ivec2 far_corner = min(base + 1, ref_size - 1);
    int w = ref_size.x;
    vec3 color = vec3(0.0);
    if (weights.x > 0.0) color += weights.x * ref_reflected_color[base.y * w + base.x].rgb;
    if (weights.y > 0.0) color += weights.y * ref_reflected_color[base.y * w + far_corner.x].rgb;
    if (weights.z > 0.0) color += weights.z * ref_reflected_color[far_corner.y * w + base.x].rgb;
    if (weights.w > 0.0) color += weights.w * ref_reflected_color[far_corner.y * w + far_corner.x].rgb;
    return color;
}

vec2 texel_uv(uint index) {
    return vec2(float(index % uint(ref_size.x)), float(index / uint(ref_size.x))) + 0.5;
}

// The 2-D mismatch of the looked-up direction in a basis (t1, t2) orthogonal to r.
vec2 mismatch(vec2 uv, vec3 r, vec3 t1, vec3 t2, out float error) {
    ivec2 base;
    vec4 weights;
    vec3 d = direction_at(uv, base, weights);
    error = dot(d, d) > 0.0 ? length(d - r) : INVALID;
    return vec2(dot(d, t1), dot(d, t2));
}

// Minimises the chord error over uv from `start`; returns the best uv, its error and steps.
vec2 search(vec2 start, vec3 r, out float best_error, out int steps) {
    vec3 helper = abs(r.x) < 0.9 ? vec3(1.0, 0.0, 0.0) : vec3(0.0, 1.0, 0.0);
    vec3 t1 = normalize(cross(r, helper));
    vec3 t2 = cross(r, t1);
    vec2 uv = start;
    float error;
    vec2 m = mismatch(uv, r, t1, t2, error);
    vec2 best_uv = uv;
    best_error = error;
    float radius = max_step;
    steps = 0;
    for (int i = 0; i < MAX_STEPS; ++i) {
        if (EARLY_EXIT == 1 && best_error < threshold_chord) break;
        ++steps;
        float error_x, error_y;
        vec2 mx = mismatch(uv + vec2(1.0, 0.0), r, t1, t2, error_x);
        vec2 my = mismatch(uv + vec2(0.0, 1.0), r, t1, t2, error_y);
        vec2 delta;
#if defined STEP_GAUSS_NEWTON
        mat2 jacobian = mat2(mx - m, my - m);  // columns: d m / d u, d m / d v
        float det = determinant(jacobian);
        if (abs(det) > 1e-12 && error < INVALID && error_x < INVALID && error_y < INVALID) {
            delta = -(inverse(jacobian) * m);
        } else {
            delta = -vec2(error_x - error, error_y - error);
        }
        float length_delta = length(delta);
        if (length_delta > radius) delta *= radius / length_delta;
#elif defined STEP_NORMALIZED
        vec2 gradient = vec2(error_x - error, error_y - error);
        delta = length(gradient) > 0.0 ? -normalize(gradient) : vec2(0.0);
#else
        vec2 gradient = vec2(error_x - error, error_y - error);
        delta = -thesis_rate * gradient * vec2(ref_size);
#endif
        float trial_error;
        vec2 trial_m = mismatch(uv + delta, r, t1, t2, trial_error);
#if defined STEP_GAUSS_NEWTON
        if (trial_error >= error) {
            radius *= 0.5;  // shrink the trust region and retry from the same point
            if (radius < 0.05) break;
            continue;
        }
        radius = min(radius * 2.0, max_step);
#endif
        uv += delta;
        m = trial_m;
        error = trial_error;
        if (error < best_error) {
            best_error = error;
            best_uv = uv;
        }
    }
    return best_uv;
}
#endif

void main() {
    ivec2 pixel = ivec2(gl_GlobalInvocationID.xy);
    if (any(greaterThanEqual(pixel, out_size))) return;
    int here = pixel.y * out_size.x + pixel.x;
    diagnostics[here] = vec4(0.0);
#if defined METHOD_STALE
    output_color[here] = vec4(stale_color(pixel), 1.0);
    return;
#endif
    uint source = source_index[here];
    if (source == NONE) {
        output_color[here] = vec4(stale_color(pixel), 0.0);
        return;
    }
#if defined METHOD_DIFFUSE
    output_color[here] = vec4(ref_final[source].rgb, 1.0);
#elif defined METHOD_FULL
    vec4 normal_k = ref_normal[source];
    vec3 diffuse = ref_diffuse[source].rgb;
    float k = normal_k.w;
    if (k <= 0.0) {
        output_color[here] = vec4(diffuse, 1.0);
        return;
    }
    surface_point = ref_position[source].xyz;
    vec3 view_dir = normalize(surface_point - eye);
    vec3 r = reflect(view_dir, normalize(normal_k.xyz));
    vec2 uv_diff = texel_uv(source);
    float error_diff = chord_error(uv_diff, r);
    vec2 start = uv_diff;
    uint splat = reflection_index[here];
    bool settled = EARLY_EXIT == 1 && error_diff < threshold_chord;
    if (splat != NONE && !settled) {
        vec2 uv_ref = texel_uv(splat);
        float error_ref = chord_error(uv_ref, r);
        if (error_ref != error_diff) {
            vec2 blended = (error_ref * uv_diff + error_diff * uv_ref) / (error_diff + error_ref);
            float error_blended = chord_error(blended, r);
            start = error_blended < min(error_diff, error_ref) ? blended
                  : (error_ref < error_diff ? uv_ref : uv_diff);
        }
    }
    float best_error = error_diff;
    int steps = 0;
    vec2 uv = settled ? uv_diff : search(start, r, best_error, steps);
    bool failed = best_error >= threshold_chord;
#if RESTORE_DETAIL == 1
    // Detail restoration: the reflection layer was traced with smoothed normals; move the
    // look-up by one Gauss-Newton step toward the reflection of the unsmoothed normal.
    vec3 r_detail = reflect(view_dir, normalize(ref_shading_normal[source].xyz));
    if (dot(r_detail, r) < 0.99999) {
        vec3 helper = abs(r_detail.x) < 0.9 ? vec3(1.0, 0.0, 0.0) : vec3(0.0, 1.0, 0.0);
        vec3 t1 = normalize(cross(r_detail, helper));
        vec3 t2 = cross(r_detail, t1);
        float e0, ex, ey;
        vec2 m0 = mismatch(uv, r_detail, t1, t2, e0);
        vec2 mx = mismatch(uv + vec2(1.0, 0.0), r_detail, t1, t2, ex);
        vec2 my = mismatch(uv + vec2(0.0, 1.0), r_detail, t1, t2, ey);
        mat2 jacobian = mat2(mx - m0, my - m0);
        if (abs(determinant(jacobian)) > 1e-12 && max(e0, max(ex, ey)) < INVALID) {
            vec2 offset = -(inverse(jacobian) * m0);
            float length_offset = length(offset);
            uv += length_offset > max_step ? offset * (max_step / length_offset) : offset;
        }
    }
#endif
    vec3 reflected = reflected_color_at(uv);
    output_color[here] = vec4(mix(diffuse, reflected, k), 1.0);
    float angle = 2.0 * asin(clamp(0.5 * best_error, 0.0, 1.0));
    diagnostics[here] = vec4(float(steps), angle, failed ? 1.0 : 0.0, 1.0);
    if (failed) status[here] |= FAILED_BIT;
#endif
}
