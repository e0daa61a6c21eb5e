// The per-pixel search of the full method (warp_blend.glsl; the refraction searches of
// warp_glass.glsl too): Gauss-Newton, normalised-gradient or the thesis's steps over reference
// uv toward a wanted direction, on reflection_lookup.glsl's look-ups. Needs the uniforms
// exit_chord, max_step, thesis_rate and max_travel, INVALID, MAX_STEPS, EARLY_EXIT,
// EDGE_FALLBACK and a STEP_ rule.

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

// A match this close has converged: float rounding, not the search, decides the rest
// (without early exit a search runs until here, its trust region collapses or its steps
// are spent).
const float CONVERGED_CHORD = 1e-4;

#if defined GLASS_SEARCH
// The refraction searches (warp_glass.glsl) stop at a finer angle than the reflection's
// (GLASS_EXIT_SHARE of it): the glass bends an error at the exit into a larger one where
// the light ends.
const float GLASS_EXIT_SHARE = 0.25;
#define SEARCH_EXIT_CHORD (GLASS_EXIT_SHARE * exit_chord)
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
        if (best_error < (EARLY_EXIT == 1 ? SEARCH_EXIT_CHORD : CONVERGED_CHORD)) break;
        if (error >= INVALID) break;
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
    // A best match in an edge cell may be a false one: the best match seen in a clean cell
    // takes its place if it is itself acceptable (within the threshold; the broad fallback,
    // EDGE_FALLBACK 2, takes any); otherwise the edge match, the better of two doubtful ones,
    // stays.
    float acceptable = EDGE_FALLBACK == 2 ? INVALID : threshold_chord;
    if (EDGE_FALLBACK >= 1 && best.edge && clean_error < acceptable) {
        best_uv = clean_uv;
        best_error = clean_error;
        return clean;
    }
    return best;
}
