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
// with one-pixel finite differences, stopping once the angle is below the exit angle and
// keeping the best uv seen. Pixels that never reach the threshold are "failed" and use the
// best uv found. Two guards against false matches, which lie past a reflected object's edge,
// where the bilinear look-up mixes object and background texels, and far from the start:
// a Gauss-Newton step never takes the search more than max_travel pixels from its start,
// and with EDGE_FALLBACK a best match in an edge cell (its texels reflect sky and hits, or
// hits more than 1.5 times apart) gives way to the best one seen in a cell that is none.
// Pixels no warped point reached show the stale image there (and are counted as undefined);
// so do, for the stale method, pixels the reference does not cover.
// Defines: LOCAL_X, LOCAL_Y, METHOD_STALE, METHOD_DIFFUSE or METHOD_FULL; for the warping
// methods FILL_RADIUS (0: no filling) and FILL_FARTHEST or FILL_NEAREST; for FULL: MAX_STEPS,
// STEP_GAUSS_NEWTON | STEP_NORMALIZED | STEP_THESIS, EARLY_EXIT (0/1), RESTORE_DETAIL (0/1),
// EDGE_FALLBACK (0/1).

layout(local_size_x = LOCAL_X, local_size_y = LOCAL_Y) in;

#include "reference.glsl"

layout(std430, binding = DIFFUSE_DEPTH_BINDING) readonly buffer DiffuseDepth { uint diffuse_depth[]; };
layout(std430, binding = DIFFUSE_INDEX_BINDING) readonly buffer DiffuseIndex { uint diffuse_index[]; };
layout(std430, binding = REFLECTION_INDEX_BINDING) readonly buffer ReflectionIndex { uint reflection_index[]; };
layout(std430, binding = STATUS_BINDING) writeonly buffer Status { uint status[]; };  // SPLATTED/FILLED/UNDEFINED | FAILED_BIT
layout(std430, binding = COLOR_BINDING) writeonly buffer Output { vec4 output_color[]; };
// x: search steps taken, y: final angle (radians), z: 1 if the search failed, w: 1 if reflective
layout(std430, binding = DIAGNOSTICS_BINDING) writeonly buffer Diagnostics { vec4 diagnostics[]; };

uniform ivec2 out_size;
uniform vec3 eye;
uniform vec2 stale_scale;      // display NDC -> reference NDC at the reference pose
uniform float threshold_chord;  // 2 sin(threshold / 2): chord length of the angle threshold
uniform float exit_chord;  // the same for the early-exit angle (<= the threshold)
uniform float max_step;         // trust-region radius in reference pixels
uniform float thesis_rate;      // STEP_THESIS: uv step = -rate * gradient (uv in [0, 1])
uniform float max_travel;       // farthest the Gauss-Newton search goes from its start, pixels
#if defined HAS_GLASS
// The display camera's rays: normalize(view_forward + ndc.x * view_right + ndc.y * view_up).
uniform vec3 view_forward;
uniform vec3 view_right;
uniform vec3 view_up;
#endif

const uint NONE = 0xFFFFFFFFu;
// SPLATTED, FILLED, UNDEFINED and FAILED_BIT are #defined from client.warp_settings.WarpStatus.
const float INVALID = 4.0;  // larger than any chord between unit vectors

// The reference composite (1 - k) * diffuse + k * reflected at a texel.
vec3 final_color(ivec2 texel) {
    uvec4 g = geometry_at(texel);
    uvec2 c = colors_at(texel);
    vec3 opaque = reflects(g) ? mix(diffuse_color(c), reflected_color_of(c), reflectivity(g))
                              : diffuse_color(c);
#if defined HAS_GLASS
    if (transmissive(g)) return glass_composite(texel, g, opaque, reflected_color_of(c));
#endif
    return opaque;
}

// The reference composite at the display pixel, seen from the reference pose; false (and
// black) where the display sees past the reference's edge.
bool stale_color(ivec2 pixel, out vec3 color) {
    vec2 ndc = vec2((float(pixel.x) + 0.5) / float(out_size.x) * 2.0 - 1.0,
                    1.0 - (float(pixel.y) + 0.5) / float(out_size.y) * 2.0);
    vec2 ref_ndc = ndc * stale_scale;
    color = vec3(0.0);
    if (any(greaterThan(abs(ref_ndc), vec2(1.0)))) return false;
    ivec2 texel = ivec2(floor(vec2(ref_ndc.x + 1.0, 1.0 - ref_ndc.y) * 0.5 * vec2(ref_size)));
    texel = clamp(texel, ivec2(0), ref_size - 1);
    color = final_color(texel);
    return true;
}

#if !defined METHOD_STALE
// The reference pixel a display pixel shows: the splat that won its depth test or, for a
// hole, one from the nearest ring (Chebyshev distance 1, 2, ... FILL_RADIUS) that holds
// splatted pixels: the one whose depth is farthest from the camera (FILL_FARTHEST:
// disocclusions usually reveal the background) or nearest to it (FILL_NEAREST, as LRR14
// propose). NONE if there is none. Stopping at the first ring keeps cracks (ring 1) cheap.
uint resolve_source(ivec2 pixel, out uint state) {
    uint own = diffuse_index[pixel.y * out_size.x + pixel.x];
    state = SPLATTED;
    if (own != NONE) return own;
    uint best_index = NONE;
    uint best_key = 0u;
    for (int ring = 1; ring <= FILL_RADIUS && best_index == NONE; ++ring) {
        for (int dy = -ring; dy <= ring; ++dy) {
            int step_x = abs(dy) == ring ? 1 : 2 * ring;  // full rows at the top and bottom
            for (int dx = -ring; dx <= ring; dx += step_x) {
                ivec2 other = pixel + ivec2(dx, dy);
                if (any(lessThan(other, ivec2(0))) || any(greaterThanEqual(other, out_size))) continue;
                int there = other.y * out_size.x + other.x;
                uint index = diffuse_index[there];
                if (index == NONE) continue;
                uint key = diffuse_depth[there];
  #if defined FILL_NEAREST
                bool better = key < best_key;
  #else
                bool better = key > best_key;
  #endif
                if (best_index == NONE || better) {
                    best_index = index;
                    best_key = key;
                }
            }
        }
    }
    state = best_index == NONE ? UNDEFINED : FILLED;
    return best_index;
}
#endif

#if defined METHOD_FULL
#include "reflection_lookup.glsl"

vec2 texel_uv(uint index) {
    return vec2(texel_of(index)) + 0.5;
}

// Gauss-Newton on the 3-D residual d(uv) - r (least squares on the 2-D mismatch), clamped
// to the trust-region radius; a gradient step where the normal matrix is singular.
vec2 search_step_gauss_newton(Lookup lookup, vec3 r, float radius) {
    vec3 residual = lookup.direction - r;
    vec2 projected = vec2(dot(residual, lookup.d_du), dot(residual, lookup.d_dv));
    mat2 normal_matrix = mat2(dot(lookup.d_du, lookup.d_du), dot(lookup.d_du, lookup.d_dv),
                              dot(lookup.d_du, lookup.d_dv), dot(lookup.d_dv, lookup.d_dv));
    float det = determinant(normal_matrix);
    vec2 delta = abs(det) > 1e-16 ? -(inverse(normal_matrix) * projected) : -projected;
    float length_delta = length(delta);
    return length_delta > radius ? delta * (radius / length_delta) : delta;
}

// The uv step of the chosen rule from the look-up at uv toward direction r.
vec2 search_step(Lookup lookup, vec3 r, float error, float radius) {
#if defined STEP_GAUSS_NEWTON
    return search_step_gauss_newton(lookup, r, radius);
#else
    // Gradient of the chord error |d(uv) - r| by the chain rule.
    vec3 residual = lookup.direction - r;
    vec2 gradient = vec2(dot(residual, lookup.d_du), dot(residual, lookup.d_dv)) / max(error, 1e-12);
  #if defined STEP_NORMALIZED
    return length(gradient) > 0.0 ? -normalize(gradient) : vec2(0.0);
  #else
    // The thesis steps uv in [0, 1] by -rate * d(error)/d(uv); d(error)/d(uv) is the
    // per-pixel gradient times the size, and a uv step spans size pixels: rate * size^2.
    return -thesis_rate * gradient * vec2(ref_size) * vec2(ref_size);
  #endif
#endif
}

#if defined HAS_GLASS
// The refraction searches stop at a finer angle than the reflection's (GLASS_EXIT_SHARE of
// it): the glass bends an error at the exit into a larger one where the light ends.
const float GLASS_EXIT_SHARE = 0.25;
float search_exit_chord;  // exit_chord, or its share in the refraction searches
#define SEARCH_EXIT_CHORD search_exit_chord
#else
#define SEARCH_EXIT_CHORD exit_chord
#endif

// Minimises the chord error over uv from `start`; returns the look-up at the best uv seen.
Lookup search(vec2 start, vec3 r, out vec2 best_uv, out float best_error, out int steps) {
    vec2 uv = start;
    Lookup current = look_up(uv);
    float error = lookup_error(current, r);
    Lookup best = current;
    best_uv = uv;
    best_error = error;
    Lookup clean = current;  // the best seen in a cell that is no reflected edge
    vec2 clean_uv = uv;
    float clean_error = current.edge ? INVALID : error;
    float radius = max_step;
    steps = 0;
    for (int i = 0; i < MAX_STEPS; ++i) {
        if ((EARLY_EXIT == 1 && best_error < SEARCH_EXIT_CHORD) || error >= INVALID) break;
        ++steps;
        vec2 delta = search_step(current, r, error, radius);
        Lookup trial = look_up(uv + delta);
        float trial_error = lookup_error(trial, r);
#if defined STEP_GAUSS_NEWTON
        if (trial_error >= error || length(uv + delta - start) > max_travel) {
            radius = 0.5 * min(radius, length(delta));  // shrink the trust region, retry
            if (radius < 0.01) break;
            continue;
        }
        radius = min(2.0 * max(radius, length(delta)), max_step);
#endif
        uv += delta;
        current = trial;
        error = trial_error;
        if (error < best_error) {
            best = current;
            best_error = error;
            best_uv = uv;
        }
        if (!current.edge && error < clean_error) {
            clean = current;
            clean_error = error;
            clean_uv = uv;
        }
    }
    if (EDGE_FALLBACK == 1 && best.edge && clean_error < INVALID) {  // may be a false match
        best_uv = clean_uv;
        best_error = clean_error;
        return clean;
    }
    return best;
}

#if defined HAS_GLASS
// The refracted colour a display pixel sees through glass (docs/layers.md "Refraction"): the
// reference texel whose stored path explains the new view ray, found as the reflection is, by
// the same search over different points. A solid takes two searches: the texel whose exit
// point lies along the new inside ray from x', then, from that exit, the texel whose end lies
// along the new leaving ray (the exit normal read off the stored directions). A sheet takes
// the second alone, from x' along the view ray. Held paths keep their light on the surface.
vec3 through_glass(ivec2 source_texel, uvec4 g, vec3 view_dir, vec3 normal) {
    if (held(g)) return refracted_color_at(source_texel);
    vec4 material = glass_material(g);
    search_exit_chord = GLASS_EXIT_SHARE * exit_chord;
    vec3 origin = surface_point;
    vec3 along = view_dir;
    vec2 start = vec2(source_texel) + 0.5;
    vec2 uv;
    float error;
    int steps;
    if (material.z < 0.5) {
        vec3 inside = refract(view_dir, normal, 1.0 / material.y);
        lookup_layer = 1;
        Lookup exit_cell = search(start, inside, uv, error, steps);
        if (error >= threshold_chord) {
            lookup_layer = 0;
            return refracted_color_at(source_texel);
        }
        // The cell's exit point and the stored path of its heaviest texel.
        ivec2 corners[4] = ivec2[4](exit_cell.base, exit_cell.base + ivec2(1, 0),
                                    exit_cell.base + ivec2(0, 1), exit_cell.base + ivec2(1, 1));
        float weights[4] = float[4](exit_cell.weights.x, exit_cell.weights.y, exit_cell.weights.z,
                                    exit_cell.weights.w);
        vec3 exit_point = vec3(0.0);
        int heaviest = 0;
        for (int i = 0; i < 4; ++i) {
            ivec2 texel = min(corners[i], ref_size - 1);
            corners[i] = texel;
            exit_point += weights[i] * texelFetch(ref_exits, texel, 0).xyz;
            if (weights[i] > weights[heaviest]) heaviest = i;
        }
        ivec2 texel = corners[heaviest];
        uvec4 stored = geometry_at(texel);
        vec4 stored_exit, stored_end;
        glass_path(texel, stored, stored_exit, stored_end);
        vec3 stored_inside = refract(ref_ray(texel), shading_normal(texel, stored), 1.0 / material.y);
        vec3 stored_leaving = stored_end.w == 0.0 ? stored_end.xyz
                                                  : normalize(stored_end.xyz - stored_exit.xyz);
        along = leaving_direction(inside, stored_inside, stored_leaving, material.y);
        if (dot(along, along) <= 0.0) {  // reflected totally inside for this view
            lookup_layer = 0;
            return refracted_color_at(source_texel);
        }
        origin = exit_point;
        start = uv;
    }
    surface_point = origin;
    lookup_layer = 2;
    Lookup end_cell = search(start, along, uv, error, steps);
    lookup_layer = 0;
    if (error >= threshold_chord) return refracted_color_at(source_texel);
    vec3 color = vec3(0.0);
    ivec2 base = end_cell.base;
    ivec2 far_corner = min(base + 1, ref_size - 1);
    color += end_cell.weights.x * refracted_color_at(base);
    color += end_cell.weights.y * refracted_color_at(ivec2(far_corner.x, base.y));
    color += end_cell.weights.z * refracted_color_at(ivec2(base.x, far_corner.y));
    color += end_cell.weights.w * refracted_color_at(far_corner);
    return color;
}
#endif

#if RESTORE_DETAIL == 1
const int DETAIL_STEPS = 4;

// Detail restoration: the reflection layer was traced with smoothed normals, so the search
// matched the smooth reflection. A few Gauss-Newton steps from there toward the reflection
// of the unsmoothed normal move the look-up by the detail the smoothing removed (never to
// a worse match than where they started).
Lookup restore_detail(Lookup found, vec2 uv, vec3 view_dir, ivec2 source, uvec4 g) {
    vec3 r_detail = reflect(view_dir, shading_normal(source, g));
    float error = lookup_error(found, r_detail);
    float radius = max_step;
    for (int i = 0; i < DETAIL_STEPS && error < INVALID && error >= exit_chord; ++i) {
        vec2 delta = search_step_gauss_newton(found, r_detail, radius);
        Lookup moved = look_up(uv + delta);
        float moved_error = lookup_error(moved, r_detail);
        if (moved_error >= error) {
            radius = 0.5 * min(radius, length(delta));
            continue;
        }
        uv += delta;
        found = moved;
        error = moved_error;
    }
    return found;
}
#endif
#endif

void main() {
    ivec2 pixel = ivec2(gl_GlobalInvocationID.xy);
    if (any(greaterThanEqual(pixel, out_size))) return;
    int here = pixel.y * out_size.x + pixel.x;
#if defined HAS_GLASS && defined METHOD_FULL
    search_exit_chord = exit_chord;
#endif
    diagnostics[here] = vec4(0.0);
    vec3 stale;
#if defined METHOD_STALE
    bool inside = stale_color(pixel, stale);
    output_color[here] = vec4(stale, 1.0);
    status[here] = inside ? SPLATTED : UNDEFINED;
#else
    uint state;
    uint source = resolve_source(pixel, state);
    status[here] = state;
    if (source == NONE) {
        stale_color(pixel, stale);
        output_color[here] = vec4(stale, 0.0);
        return;
    }
    ivec2 source_texel = texel_of(source);
  #if defined METHOD_DIFFUSE
    output_color[here] = vec4(final_color(source_texel), 1.0);
  #else
    uvec4 g = geometry_at(source_texel);
    uvec2 colors = colors_at(source_texel);
    vec3 diffuse = diffuse_color(colors);
    if (!reflects(g)) {  // non-reflective pixels need no other layer
        output_color[here] = vec4(diffuse, 1.0);
        return;
    }
    float k = reflectivity(g);
    surface_point = texel_position(g, source_texel).xyz;
    vec3 view_dir = normalize(surface_point - eye);
    vec3 r = reflect(view_dir, word_normal(g.y));
    vec2 uv_diff = texel_uv(source);
    float error_diff = texel_error(source, r);
    vec2 start = uv_diff;
    uint splat = reflection_index[here];
    bool settled = EARLY_EXIT == 1 && error_diff < exit_chord;
    if (splat != NONE && !settled) {
        vec2 uv_ref = texel_uv(splat);
        float error_ref = texel_error(splat, r);
        if (error_ref < INVALID && error_diff < INVALID && error_ref != error_diff) {
            // Each candidate weighted by the other's error (a tie keeps uvDiff, not the mean).
            start = (error_ref * uv_diff + error_diff * uv_ref) / (error_diff + error_ref);
        } else if (error_ref < error_diff) {
            start = uv_ref;
        }
    }
    float best_error = error_diff;
    int steps = 0;
    vec2 uv = uv_diff;
    bool at_source = settled;  // the answer is the diffuse source's own texel
    Lookup best;
    if (!settled) {
        best = search(start, r, uv, best_error, steps);
        if (best_error > error_diff) {  // the search never beat the diffuse source itself
            best_error = error_diff;
            uv = uv_diff;
            at_source = true;
        }
    }
#if RESTORE_DETAIL == 1
    if (at_source) best = look_up(uv_diff);
    vec3 reflected = reflected_color(restore_detail(best, uv, view_dir, source_texel, g));
#else
    vec3 reflected = at_source ? reflected_color_of(colors) : reflected_color(best);
#endif
    bool failed = best_error >= threshold_chord;
    vec3 color = mix(diffuse, reflected, k);
#if defined HAS_GLASS
    if (transmissive(g)) {  // Fresnel's split for the new view, the light through searched
        vec3 normal = shading_normal(source_texel, g);
        // The display pixel's own ray, met where it crosses the source texel's tangent plane
        // (the texel's point is up to a pixel off that ray, which the glass bends into more).
        vec2 ndc = vec2((float(pixel.x) + 0.5) / float(out_size.x) * 2.0 - 1.0,
                        1.0 - (float(pixel.y) + 0.5) / float(out_size.y) * 2.0);
        vec3 ray = normalize(view_forward + ndc.x * view_right + ndc.y * view_up);
        float across = dot(normal, ray);
        if (abs(across) > 1e-3) {
            float t = dot(normal, surface_point - eye) / across;
            if (t > 0.0) {
                surface_point = eye + t * ray;
                view_dir = ray;
            }
        }
        normal = dot(view_dir, normal) > 0.0 ? -normal : normal;  // seen from the other side
        vec4 material = glass_material(g);
        float f = fresnel(-dot(view_dir, normal), 1.0, material.y);
        vec3 through = through_glass(source_texel, g, view_dir, normal);
        color = mix(color, mix(through, reflected, f), material.x);
    }
#endif
    output_color[here] = vec4(color, 1.0);
    float angle = 2.0 * asin(clamp(0.5 * best_error, 0.0, 1.0));
    diagnostics[here] = vec4(float(steps), angle, failed ? 1.0 : 0.0, 1.0);
    if (failed) status[here] = state | FAILED_BIT;
  #endif
#endif
}
