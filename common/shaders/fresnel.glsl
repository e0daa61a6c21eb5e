// Fresnel's split, shared by the server's glass pass (server/shaders/glass.glsl) and the
// client's warp (client/shaders/reference.glsl), which recomputes it for the new view: both
// must use the same model (docs/scenes.md "Glass"). Included by a path relative to their
// shader folders.

// Fresnel's reflected share of unpolarised light going from index n1 into n2, at the cosine
// `cos_i` of the angle of incidence (1 past the critical angle: total internal reflection).
float fresnel(float cos_i, float n1, float n2) {
    float eta = n1 / n2;
    float sin2_t = eta * eta * max(0.0, 1.0 - cos_i * cos_i);
    if (sin2_t >= 1.0) return 1.0;
    float cos_t = sqrt(1.0 - sin2_t);
    float rs = (n1 * cos_i - n2 * cos_t) / (n1 * cos_i + n2 * cos_t);
    float rp = (n1 * cos_t - n2 * cos_i) / (n1 * cos_t + n2 * cos_i);
    return 0.5 * (rs * rs + rp * rp);
}

// An inside reflection weaker than this is not followed: all the light leaves there (the
// raytrace's paths end after one segment unless the surface reflects strongly, near or past
// the critical angle; the warp weighs the light that left by the same rule).
const float MIN_INSIDE_REFLECTION = 0.1;
