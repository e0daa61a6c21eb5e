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
// and with EDGE_FALLBACK a best match in an edge cell (its texels reflect sky and hits; in
// the broad form also hits more than 1.5 times apart) gives way to the best one seen in a
// cell that is none (if that is within the threshold; in the broad form, any).
// Pixels no warped point reached show the stale image there (and are counted as undefined);
// so do, for the stale method, pixels the reference does not cover.
// Defines: LOCAL_X, LOCAL_Y, METHOD_STALE, METHOD_DIFFUSE or METHOD_FULL; for the warping
// methods FILL_RADIUS (0: no filling) and FILL_FARTHEST or FILL_NEAREST; for FULL: MAX_STEPS,
// STEP_GAUSS_NEWTON | STEP_NORMALIZED | STEP_THESIS, EARLY_EXIT (0/1), RESTORE_DETAIL (0/1),
// EDGE_FALLBACK (0 off, 1 sky beside hits, 2 the broad form of --bounded).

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
#if defined HAS_GLASS && defined METHOD_FULL
// The glass pixels for warp_glass.glsl: their count, then (display index, source index) pairs.
layout(std430, binding = GLASS_PIXELS_BINDING) buffer GlassPixels { uint glass_pixels[]; };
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

#include "warp_search.glsl"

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
#if defined HAS_GLASS
    if (transmissive(g)) {
        // warp_glass.glsl, a pass over the glass pixels listed here, searches their reflection
        // and their light through and writes their colour; none of that is compiled in here,
        // where it would slow every pixel on llvmpipe, glass or not (so is the reference's
        // composite, which that pass overwrites: 8 % of this pass at 720p).
        uint slot = atomicAdd(glass_pixels[0], 1u);
        glass_pixels[1u + 2u * slot] = uint(here);
        glass_pixels[2u + 2u * slot] = source;
        output_color[here] = vec4(0.0, 0.0, 0.0, 1.0);
        float angle = 2.0 * asin(clamp(0.5 * error_diff, 0.0, 1.0));
        diagnostics[here] = vec4(0.0, angle, 0.0, 1.0);
        return;
    }
#endif
    vec2 start = uv_diff;
    uint splat = reflection_index[here];
    bool settled = error_diff < (EARLY_EXIT == 1 ? exit_chord : CONVERGED_CHORD);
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
    output_color[here] = vec4(color, 1.0);
    float angle = 2.0 * asin(clamp(0.5 * best_error, 0.0, 1.0));
    diagnostics[here] = vec4(float(steps), angle, failed ? 1.0 : 0.0, 1.0);
    if (failed) status[here] = state | FAILED_BIT;
  #endif
#endif
}
